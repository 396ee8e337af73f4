"""``uavfuse alerts ack ALERT_ID --by NAME [--note T]``: acknowledge an alert.

Puts an ``AlertAck`` on ``uavfuse/<site>/fusion/ack`` (``common/README.md``, "Acknowledge and
escalate") and asks ``uavfuse/<site>/fusion/acks?request_id=R`` until the fusion service
answers with the result (``--wait`` seconds, default 5): ``acked`` (exit 0, who and when
printed), ``already_acked`` (exit 0, the first acknowledgement printed), ``unknown_alert``
or ``wrong_site`` (exit 5), no answer (exit 5: in secure mode a put from an identity other
than ``operator`` is dropped by the router). In secure mode (``bus.secure``) the command
refuses to run unless its certificate's CN is ``operator``.

Exit codes: 0 acknowledged, 2 bad arguments or config or wrong identity, 3 router
unreachable, 5 refused or no answer.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import uuid

from common import exitcodes, keys
from common.logs import setup_logging
from services.ops.acl import OPERATOR_CN  # the certificate identity that may acknowledge (uavfuse deploy acl)

__all__ = ["OPERATOR_CN", "add_arguments", "run"]



def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("alert_id", type=int, help="the alert to acknowledge (its alert_id)")
    p.add_argument("--by", required=True, help="who acknowledges (1-64 printable characters)")
    p.add_argument("--note", default="", help="a note (at most 500 characters)")
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (env UAVFUSE_SITE)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="router endpoint")
    p.add_argument("--tls-cert", default=None, help="this operator's certificate (env UAVFUSE_TLS_CERT)")
    p.add_argument("--tls-key", default=None, help="its key (env UAVFUSE_TLS_KEY)")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the fusion service's answer")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from common.bus import Bus, BusUnavailable
    from services.common_args import check_identity, load_site_or_exit
    from services.fusion.acks import ack_payload

    setup_logging(args.log_level)
    err = sys.stderr
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    if site.bus.secure and not check_identity(site, OPERATOR_CN):
        print(f"uavfuse alerts ack: in secure mode only the '{OPERATOR_CN}' identity may acknowledge "
              "(uavfuse certs issue --cn operator; UAVFUSE_TLS_CERT / UAVFUSE_TLS_KEY)", file=err)
        return exitcodes.BAD_CONFIG
    name, request_id = site.site.name, uuid.uuid4().hex
    try:
        payload = ack_payload(name, args.alert_id, args.by, args.note, request_id, time.time_ns())
    except ValidationError as e:
        print(f"uavfuse alerts ack: {e.errors()[0]['loc'][0]}: {e.errors()[0]['msg']}", file=err)
        return exitcodes.BAD_CONFIG
    bus_settings = site.bus.model_copy(update={"connect_timeout_ms": min(site.bus.connect_timeout_ms, 3000)})
    try:
        bus = Bus(bus_settings).open()
    except BusUnavailable:
        print(f"uavfuse alerts ack: cannot reach the Zenoh router at {', '.join(bus_settings.connect)}", file=err)
        return exitcodes.BUS_UNAVAILABLE
    try:
        return _ack(bus, name, request_id, payload, args)
    finally:
        bus.close()


def _ack(bus, name: str, request_id: str, payload: bytes, args) -> int:
    bus.put(keys.fusion(name, "ack"), payload)
    deadline, result = time.monotonic() + max(args.wait, 0.1), None
    while time.monotonic() < deadline:
        for r in bus.query(f"{keys.fusion(name, 'acks')}?request_id={request_id}", timeout_s=1.0):
            try:
                res = json.loads(r.payload)
            except ValueError:
                continue
            if res.get("result") not in (None, "pending"):
                result = res
        if result is not None:
            break
        time.sleep(0.1)
    if result is None:
        result = {"alert_id": args.alert_id, "request_id": request_id, "result": "no_answer", "acked": False}
    if args.json:
        print(json.dumps(result))
    elif result["result"] in ("acked", "already_acked"):
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(result["ack_ns"] / 1e9))
        first = " (acknowledged before)" if result["result"] == "already_acked" else ""
        print(f"alert {result['alert_id']} acknowledged by {result['by']} at {when} UTC{first}")
    else:
        why = {"unknown_alert": "no such alert in the fusion history", "wrong_site": "the site names differ",
               "no_answer": "no answer from the fusion service (is it running? in secure mode, only the "
                            "'operator' identity may acknowledge)"}.get(result["result"], result["result"])
        print(f"uavfuse alerts ack: alert {args.alert_id} not acknowledged: {why}", file=sys.stderr)
    return exitcodes.OK if result["result"] in ("acked", "already_acked") else exitcodes.CHECK_FAILED
