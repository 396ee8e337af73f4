"""From a decoded alert to the notifications the sinks get (pure: no I/O).

The document every sink sends is the alert itself (``Alert.model_dump(mode="json")``: the
wire fields of ``common/README.md``) with ``severity`` always set: the alert's own, or the
site's ``[notify] default_severity`` when the alert carries none (a version-1/2 alert, from a
fusion service before zones and rules). Each sink gets its own :class:`Notification` (its own
delivery bookkeeping) sharing the one document and its JSON body.
"""

from __future__ import annotations

import dataclasses
import json

from common.messages import Alert
from services.notify.delivery import Notification

__all__ = ["alert_document", "fan_out", "notification", "severity_of"]


def severity_of(alert: Alert, default: str) -> str:
    """The alert's severity, or ``default`` when it has none (alerts before schema version 3)."""
    return getattr(alert, "severity", None) or default


def alert_document(alert: Alert, default_severity: str) -> dict:
    """The JSON document sent for ``alert``: its wire fields, ``severity`` resolved."""
    doc = alert.model_dump(mode="json")
    doc["severity"] = severity_of(alert, default_severity)
    return doc


def notification(alert: Alert, default_severity: str, received_ns: int) -> Notification:
    """One :class:`Notification` for ``alert`` (copied per sink by :func:`fan_out`)."""
    doc = alert_document(alert, default_severity)
    return Notification(alert_id=alert.alert_id, track_id=alert.track_id, event=alert.event,
                        severity=doc["severity"], zones=tuple(getattr(alert, "zones", ()) or ()), doc=doc,
                        body=json.dumps(doc, separators=(",", ":")).encode(), received_ns=received_ns)


def fan_out(n: Notification, sinks: list) -> tuple[int, int]:
    """Offer a copy of ``n`` to every sink that accepts it; (offered, of which queued)."""
    offered = queued = 0
    for sink in sinks:
        copy = dataclasses.replace(n)
        if sink.accepts(copy):
            offered += 1
            queued += sink.offer(copy)
    return offered, queued
