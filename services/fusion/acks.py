"""Operators' acknowledgements: ``AlertAck`` puts in, ``ack`` alerts and the ack-state queryable out.

:class:`AckDesk` is the fusion service's acknowledgement path (the service owns the Zenoh
side). An ``AlertAck`` (``uavfuse/<site>/fusion/ack``, see ``common/README.md``) is decoded
and checked: its site must be this one (``wrong_site``), the alert must be in the history
(``unknown_alert``) and not acknowledged before (``already_acked``: the first
acknowledgement stands). Acknowledging an ``escalate`` alert acknowledges the alert it
re-notifies. An accepted one is stored in the history (who, when, note) and stops that
alert's re-notification (:meth:`services.fusion.engine.FusionEngine.acknowledge`), and an
``ack`` alert is made for the service to store and publish. Every request's result is kept
(the newest ``RESULTS_KEPT``) for the ``uavfuse/<site>/fusion/acks`` queryable:
``request_id=R``, ``alert_id=N`` or ``unacked=1`` -> JSON. Bad payloads are refused with
the codec's typed errors and counted by the caller; nothing here raises on bad input.

On construction (the service's start) the desk resumes the history's unacknowledged
critical alerts in the engine's zone monitor (:mod:`services.fusion.escalation`), so a
fusion restart neither forgets an open escalation nor repeats an acknowledged one.
"""

from __future__ import annotations

import json
import logging
import time
from collections import OrderedDict

from common.codec import WireError, decode, encode
from common.messages import Alert, AlertAck

__all__ = ["RESULTS_KEPT", "AckDesk", "ack_payload", "parse_ack_parameters"]

RESULTS_KEPT = 1024
log = logging.getLogger("uavfuse.fusion")


def parse_ack_parameters(params: str) -> dict:
    """``request_id=R``, ``alert_id=N`` or ``unacked=1`` (``;`` or ``&`` separated); ValueError otherwise."""
    out: dict = {}
    for part in filter(None, str(params).replace("&", ";").split(";")):
        name, _, value = part.partition("=")
        if name == "alert_id":
            try:
                out[name] = int(value)
            except ValueError:
                raise ValueError(f"alert_id must be an integer, got {value!r}") from None
        elif name in ("request_id", "unacked"):
            out[name] = value
        else:
            raise ValueError(f"unknown ack parameter {name!r} (request_id, alert_id, unacked)")
    return out


class AckDesk:
    """Acknowledgements against the service's history and engine."""

    def __init__(self, site_name: str, history, engine):
        self.site_name = site_name
        self.history = history
        self.engine = engine
        self.results: OrderedDict[str, dict] = OrderedDict()
        self.resumed: list[int] = []
        zones = getattr(engine, "zones", None)
        if zones:
            self.resumed = zones.resume(history.open_escalations(), time.time_ns())
            if self.resumed:
                log.info("resumed %d unacknowledged critical alert(s): %s", len(self.resumed),
                         ",".join(map(str, self.resumed)))

    def _result(self, request_id: str, result: dict) -> dict:
        self.results[request_id] = result
        self.results.move_to_end(request_id)
        while len(self.results) > RESULTS_KEPT:
            self.results.popitem(last=False)
        return result

    def on_ack(self, payload: bytes, now_ns: int) -> tuple[Alert | None, dict]:
        """One put: ``(ack alert to store and publish, or None; the request's result)``.

        Raises :class:`common.codec.WireError` for a payload that is not a valid ``AlertAck``.
        """
        ack = decode(payload, AlertAck)
        base = {"alert_id": ack.alert_id, "request_id": ack.request_id}
        if ack.site != self.site_name:
            return None, self._result(ack.request_id, {**base, "result": "wrong_site", "acked": False})
        raw = self.history.payload(ack.alert_id)
        if raw is None:
            return None, self._result(ack.request_id, {**base, "result": "unknown_alert", "acked": False})
        try:
            acked = decode(raw, Alert, max_bytes=64 << 20)
        except WireError:
            return None, self._result(ack.request_id, {**base, "result": "unknown_alert", "acked": False})
        if acked.event == "escalate" and acked.about_alert_id is not None:
            target = self.history.payload(acked.about_alert_id)
            if target is not None:
                acked = decode(target, Alert, max_bytes=64 << 20)
        prior = self.history.ack_of(acked.alert_id)
        if prior is not None:
            return None, self._result(ack.request_id, {**base, **self._state(acked.alert_id, prior),
                                                       "result": "already_acked"})
        msg = self.engine.policy.ack_alert(acked, ack, now_ns)
        self.history.record_ack(acked.alert_id, ack.by, ack.note, now_ns, ack.request_id, msg.alert_id)
        self.engine.acknowledge(acked.alert_id)
        return msg, self._result(ack.request_id, {**base, **self._state(acked.alert_id, self.history.ack_of(
            acked.alert_id)), "result": "acked"})

    @staticmethod
    def _state(alert_id: int, row: dict) -> dict:
        return {"alert_id": alert_id, "acked": True, "by": row["by"], "note": row["note"], "ack_ns": row["ack_ns"],
                "ack_alert_id": row["ack_alert_id"]}

    def answer(self, params: str) -> bytes:
        """The ``fusion/acks`` queryable's JSON reply for ``params`` (see the module docstring)."""
        q = parse_ack_parameters(params)
        if "unacked" in q:
            return json.dumps({"unacked": self.history.unacked_critical()}).encode()
        if "request_id" in q and q["request_id"] in self.results:
            return json.dumps(self.results[q["request_id"]]).encode()
        if "alert_id" in q:
            row = self.history.ack_of(q["alert_id"])
            known = self.history.payload(q["alert_id"]) is not None
            res = self._state(q["alert_id"], row) | {"result": "acked"} if row else {
                "alert_id": q["alert_id"], "acked": False, "result": "pending" if known else "unknown_alert"}
            return json.dumps(res).encode()
        return json.dumps({"request_id": q.get("request_id"), "acked": False, "result": "pending"}).encode()


def ack_payload(site: str, alert_id: int, by: str, note: str, request_id: str, stamp_ns: int) -> bytes:
    """An encoded ``AlertAck`` (what ``uavfuse alerts ack`` and the console put)."""
    return encode(AlertAck(site=site, alert_id=alert_id, by=by, note=note, request_id=request_id, stamp_ns=stamp_ns))
