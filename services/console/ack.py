"""Acknowledging an alert the way the wire contract says (common/README.md, "Acknowledge and escalate").

The console never stores acknowledgements itself: it puts an :class:`common.messages.AlertAck`
on ``uavfuse/<site>/fusion/ack`` (``by`` = the logged-in operator) and reads the result from
the fusion service's ``uavfuse/<site>/fusion/acks`` queryable by ``request_id``, polling
until it is no longer ``pending`` (the fusion service stores it in its SQLite history and
publishes an ``ack`` alert). Errors: :class:`AckRefused` (the fusion service's reason),
``TimeoutError`` (still ``pending``: fusion down, or the router's access control dropped the
put because this console's certificate is not the ``operator`` identity).
"""

from __future__ import annotations

import json
import secrets
import time

from common import keys
from common.codec import encode
from common.messages import AlertAck

__all__ = ["AckRefused", "make_acker"]

RESULT_WAIT_S = 3.0
POLL_S = 0.1


class AckRefused(ValueError):
    """The fusion service refused the acknowledgement (``unknown_alert``, ``already_acked``, ...)."""


def make_acker(bus, site_name: str):
    """``acker(alert_id, by, note) -> dict`` (the fusion service's answer) for this site."""
    ack_key, acks_key = keys.fusion(site_name, "ack"), keys.fusion(site_name, "acks")

    def acker(alert_id: int, by: str, note: str) -> dict:
        request_id = "console-" + secrets.token_hex(8)
        msg = AlertAck(site=site_name, alert_id=alert_id, by=by, note=note, request_id=request_id,
                       stamp_ns=time.time_ns())
        bus.put(ack_key, encode(msg))
        deadline = time.monotonic() + RESULT_WAIT_S
        while True:
            replies = bus.query(f"{acks_key}?request_id={request_id}", timeout_s=1.0)
            result = json.loads(replies[0].payload) if replies else {"result": "pending"}
            if result.get("result") == "acked":
                return result
            if result.get("result") not in (None, "pending"):
                raise AckRefused(f"acknowledgement refused: {result.get('result')}")
            if time.monotonic() >= deadline:
                raise TimeoutError("the fusion service did not confirm the acknowledgement (is it running, and "
                                   "may this console's identity acknowledge?)")
            time.sleep(POLL_S)

    return acker
