"""The router never dials its own listener from the site's ``bus.connect`` (it did, every 0.5 s)."""

from services.ops.router import dials_itself


def test_the_sites_client_endpoint_on_this_machine_is_not_dialled():
    assert dials_itself("tls/127.0.0.1:7447", ["tls/0.0.0.0:7447"])  # the unit's listener, the site's address
    assert dials_itself("tcp/127.0.0.1:7447", ["tcp/127.0.0.1:7447"])
    assert dials_itself("tcp/localhost:7447", ["tcp/[::]:7447"])


def test_another_router_or_port_is_still_a_peer():
    assert not dials_itself("tls/127.0.0.1:7448", ["tls/0.0.0.0:7447"])  # another port
    assert not dials_itself("tcp/127.0.0.1:7447", ["tls/0.0.0.0:7447"])  # another protocol
    assert not dials_itself("tcp/192.0.2.10:7447", ["tcp/0.0.0.0:7447"])  # TEST-NET: not this machine
    assert not dials_itself("garbage", ["tcp/0.0.0.0:7447"])
