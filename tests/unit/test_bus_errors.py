"""Zenoh errors turned into lines a user can act on (common.bus_errors)."""

from common.bus_errors import explain, strip_source_locations

TIMEOUT = ("Unable to connect to any of [Single(tcp/127.0.0.1:9)]. Timeout! at "
           "/root/.cargo/git/checkouts/zenoh-9c/cc83980/zenoh/src/net/runtime/orchestrator.rs:388.")
IN_USE = ("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: Address already in use "
          "(os error 98) at /root/.cargo/x/io/zenoh-link-commons/src/tcp.rs:61.] at /root/.cargo/x/unicast.rs:338.")


def test_rust_source_locations_are_dropped():
    assert strip_source_locations(TIMEOUT) == "Unable to connect to any of [Single(tcp/127.0.0.1:9)]. Timeout!"
    assert ".rs:" not in strip_source_locations(IN_USE)


def test_what_was_tried_and_what_to_check():
    client = explain(TIMEOUT, "client", ["tcp/127.0.0.1:9"], [])
    assert client.startswith("no Zenoh router answered at tcp/127.0.0.1:9") and "uavfuse router" in client
    router = explain(IN_USE, "router", [], ["tcp/127.0.0.1:7447"])
    assert router.startswith("cannot listen on tcp/127.0.0.1:7447: the port is taken") and ".rs:" not in router
