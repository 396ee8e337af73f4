"""Why a connect to the router failed: one real TLS handshake with this process's own files.

Zenoh reports a refused TLS handshake to the client as a connect timeout. When a client's
``zenoh.open`` times out, :func:`diagnose` makes one TLS handshake per endpoint with the
Python standard library, using the same CA, certificate and key the session used, and says
which of these it was (``None`` when it cannot tell, e.g. the handshake succeeds):

* nothing listens at the address, or nothing answers (firewall);
* the router's certificate is not signed by our CA file, or does not name the host we dial;
* the router refused *our* certificate (another CA, no certificate, a key that is not its own);
* a ``tcp/`` endpoint whose port speaks TLS (the site is secure: use ``tls/``).

Uses only ``ssl`` and ``socket``; each probe is bounded by ``timeout_s``.
"""

from __future__ import annotations

import socket
import ssl

from common.config import TlsSettings

__all__ = ["diagnose", "probe_tls", "speaks_tls"]

PROBE_TIMEOUT_S = 1.5


def _host_port(endpoint: str) -> tuple[str, str, int] | None:
    try:
        proto, addr = endpoint.split("/", 1)
        addr = addr.split("#", 1)[0].split("?", 1)[0]
        host, port = addr.rsplit(":", 1)
        return proto, host.strip("[]"), int(port)
    except ValueError:
        return None


def _connect(host: str, port: int, timeout_s: float) -> socket.socket | str:
    try:
        return socket.create_connection((host, port), timeout=timeout_s)
    except ConnectionRefusedError:
        return f"nothing listens at {host}:{port} (is `uavfuse router` running there?)"
    except TimeoutError:
        return f"no answer from {host}:{port} within {timeout_s:g} s (a firewall, or the wrong address)"
    except OSError as err:
        return f"cannot reach {host}:{port}: {err.strerror or err}"


def probe_tls(host: str, port: int, tls: TlsSettings, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """One mutual-TLS handshake with the session's files: what went wrong, or None if it worked."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        ctx.load_verify_locations(tls.root_ca_certificate)
    except (OSError, ssl.SSLError) as err:
        return f"cannot read the CA file {tls.root_ca_certificate}: {err}"
    if tls.enable_mtls:
        try:
            ctx.load_cert_chain(tls.certificate, tls.private_key)
        except (OSError, ssl.SSLError) as err:
            return (f"this process's certificate {tls.certificate} and key {tls.private_key} cannot be used "
                    f"together: {getattr(err, 'reason', None) or err}")
    sock = _connect(host, port, timeout_s)
    if isinstance(sock, str):
        return sock
    try:
        with ctx.wrap_socket(sock, server_hostname=host) as s:
            s.settimeout(timeout_s)
            try:
                s.recv(1)  # TLS 1.3: a refused client certificate arrives as an alert after the handshake
            except TimeoutError:
                return None  # the router accepted us and waits for Zenoh's hello: TLS is not the problem
            return None
    except ssl.SSLCertVerificationError as err:
        msg = err.verify_message or str(err)
        if "mismatch" in msg.lower() or "hostname" in msg.lower():
            return (f"the router's certificate does not name {host} ({msg}): issue it with "
                    f"`uavfuse certs init --san IP:{host}` (or DNS:...), or connect by a name it holds")
        return (f"TLS refused by this process: the router's certificate at {host}:{port} is not signed by the "
                f"CA in {tls.root_ca_certificate} ({msg})")
    except ssl.SSLError as err:
        reason = (err.reason or str(err)).lower().replace("_", " ")
        if "alert" in reason:
            return (f"TLS refused by the router at {host}:{port}: it rejected this process's certificate "
                    f"{tls.certificate} ({reason}); is it issued by the site's CA (`uavfuse certs issue`)?")
        return f"TLS handshake with {host}:{port} failed: {reason}"
    except (ConnectionResetError, BrokenPipeError):
        return (f"TLS refused by the router at {host}:{port}: it closed the connection during the handshake "
                f"(this process's certificate {tls.certificate} not accepted?)")
    except OSError as err:
        return f"TLS handshake with {host}:{port} failed: {err}"
    finally:
        sock.close()


def speaks_tls(host: str, port: int, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """True when the port answers a TLS client hello (a ``tcp/`` endpoint pointed at a TLS router)."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    sock = _connect(host, port, timeout_s)
    if isinstance(sock, str):
        return False
    try:
        with ctx.wrap_socket(sock, server_hostname=host):
            return True
    except ssl.SSLError as err:
        return "alert" in str(err.reason or err).lower()  # a TLS server that refused us still spoke TLS
    except OSError:
        return False
    finally:
        sock.close()


def diagnose(connect: list[str], tls: TlsSettings | None, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """What a probe of each endpoint found, for a client whose ``zenoh.open`` timed out (None: nothing)."""
    found = []
    for ep in connect:
        parts = _host_port(ep)
        if parts is None:
            continue
        proto, host, port = parts
        if proto == "tls" and tls is not None:
            why = probe_tls(host, port, tls, timeout_s)
        elif proto == "tcp" and speaks_tls(host, port, timeout_s):
            why = (f"{ep} is a TLS port: the router is secure, connect with tls/{host}:{port} and the site's CA "
                   f"([bus.tls], secure/README.md)")
        else:
            why = None
        if why:
            found.append(why)
    return "; ".join(found) or None
