"""Zenoh's errors as a user can act on them: what was tried, what went wrong, what to check.

Zenoh reports failures with Rust source locations (``Timeout! at …/orchestrator.rs:388``);
:func:`explain` drops those and says what the process tried (connect to or listen on which
endpoints) and what to check, as ``uavfuse alerts`` already did for an unreachable router.
A client's connect timeout is probed (:func:`common.tls_probe.diagnose`): a refused TLS
handshake then says so (``TLS refused by the router …``) instead of looking like a timeout.
"""

from __future__ import annotations

import re

__all__ = ["explain", "strip_source_locations"]

_RUST_AT = re.compile(r"\s*\bat \S+\.rs:\d+\.?")


def strip_source_locations(text: str) -> str:
    """Zenoh's message without its `` at /path/file.rs:NNN`` parts."""
    return re.sub(r"\s+", " ", _RUST_AT.sub("", str(text))).strip(" .[]") or str(text)


def explain(err: object, mode: str, connect: list[str], listen: list[str], tls: object = None,
            probe: bool = False) -> str:
    """One line for a failed ``zenoh.open``: the endpoints, the cause, and what to check.

    ``probe``: on a client's timeout, try each endpoint once (TLS with ``tls``, a
    :class:`common.config.TlsSettings`) and say what was found.
    """
    text = strip_source_locations(str(err))
    low = text.lower()
    if "address already in use" in low or "can not create a new" in low:
        return (f"cannot listen on {', '.join(listen) or '?'}: the port is taken (another `uavfuse router` "
                f"running?) [{text}]")
    if mode != "router" and ("timeout" in low or "unable to connect" in low):
        found = None
        if probe:
            from common.tls_probe import diagnose

            found = diagnose(connect, tls)
        if found:
            return f"cannot connect to {', '.join(connect)}: {found} [{text}]"
        return (f"no Zenoh router answered at {', '.join(connect)} (is `uavfuse router` running there, the "
                f"port open, and for tls/ the certificate signed by the site's CA?) [{text}]")
    where = f"listen on {', '.join(listen)}" if mode == "router" else f"connect to {', '.join(connect)}"
    return f"cannot {where}: {text}"
