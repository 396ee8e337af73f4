"""``uavfuse certs init/issue``: a site CA and one mutual-TLS certificate per identity.

Made with the ``openssl`` command line (the ``cryptography`` package is not a dependency):
EC P-256 keys (PKCS#8, mode 0600), X.509 v3, the CA marked ``CA:TRUE`` and leaf
certificates ``CA:FALSE`` with ``serverAuth, clientAuth`` and subject alternative names
(rustls, which Zenoh uses, checks the router's name against the SAN, never the CN).
The common name is the identity the router's access control keys on (:mod:`services.ops.acl`).

Layout of ``--out DIR``::

    ca.crt  ca.key             the site CA (keep ca.key offline in production)
    <cn>.crt  <cn>.key         one pair per identity: router, fusion, alerts, ops,
                               simulator, rooftop-<id> for every rooftop

Each process picks its pair with ``UAVFUSE_TLS_CERT`` / ``UAVFUSE_TLS_KEY`` (or
``--tls-cert`` / ``--tls-key``); the site file's ``[bus.tls]`` names the CA and the
router's pair.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from common import exitcodes
from common.config import ConfigError, load_toml, validate_site

__all__ = ["DEFAULT_SANS", "CertError", "init_ca", "issue", "issue_site"]

DEFAULT_SANS = ("DNS:localhost", "IP:127.0.0.1")
_CN = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class CertError(RuntimeError):
    """openssl failed or is missing, or a name is not usable."""


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed")
    res = subprocess.run([exe, *args], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {res.stderr.strip()[-400:]}")


def _check_cn(cn: str) -> None:
    if not _CN.match(cn):
        raise CertError(f"common name {cn!r}: use letters, digits, '.', '_' or '-' (max 64)")


def init_ca(out_dir: str | Path, name: str, days: int = 3650, force: bool = False) -> tuple[Path, Path]:
    """Create ``ca.crt``/``ca.key`` in ``out_dir`` (kept if present unless ``force``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    crt, key = out / "ca.crt", out / "ca.key"
    if crt.exists() and key.exists() and not force:
        return crt, key
    _check_cn(name)
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(key), "-out", str(crt), "-days", str(days), "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE,pathlen:0",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign",
             "-addext", "subjectKeyIdentifier=hash")
    os.chmod(key, 0o600)
    return crt, key


def issue(ca_dir: str | Path, cn: str, out_dir: str | Path | None = None, sans: tuple[str, ...] = DEFAULT_SANS,
          days: int = 825) -> tuple[Path, Path]:
    """Issue ``<cn>.crt``/``<cn>.key`` signed by the CA in ``ca_dir``; returns (cert, key)."""
    _check_cn(cn)
    ca = Path(ca_dir)
    ca_crt, ca_key = ca / "ca.crt", ca / "ca.key"
    if not (ca_crt.is_file() and ca_key.is_file()):
        raise CertError(f"no CA in {ca} (run `uavfuse certs init` first)")
    out = Path(out_dir or ca)
    out.mkdir(parents=True, exist_ok=True)
    crt, key = out / f"{cn}.crt", out / f"{cn}.key"
    for s in sans:
        if not re.match(r"^(DNS|IP):[A-Za-z0-9_.:*-]+$", s):
            raise CertError(f"subject alternative name {s!r}: use DNS:name or IP:address")
    ext = ("basicConstraints=critical,CA:FALSE\n"
           "keyUsage=critical,digitalSignature,keyEncipherment\n"
           "extendedKeyUsage=serverAuth,clientAuth\n"
           "authorityKeyIdentifier=keyid\n"
           f"subjectAltName={','.join(sans)}\n")
    with tempfile.TemporaryDirectory() as tmp:
        csr, extfile = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        extfile.write_text(ext)
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}")
        os.chmod(key, 0o600)
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key),
                 "-CAcreateserial", "-CAserial", str(Path(tmp) / "ca.srl"), "-out", str(crt),
                 "-days", str(days), "-sha256", "-extfile", str(extfile))
    return crt, key


def issue_site(site_path: str | Path, out_dir: str | Path, sans: tuple[str, ...] = DEFAULT_SANS,
               days: int = 825) -> list[Path]:
    """CA plus one certificate per identity of the site (see :func:`services.ops.acl.identities`)."""
    from services.ops.acl import identities

    site = validate_site(load_toml(site_path), str(site_path))  # cert files need not exist yet
    init_ca(out_dir, f"uavfuse-{site.site.name}-ca")
    return [issue(out_dir, cn, out_dir, sans, days)[0] for cn in identities(site)]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["init", "issue"],
                   help="init: CA + every identity of --site; issue: one more certificate (--cn)")
    p.add_argument("--site", help="site TOML (init)")
    p.add_argument("--out", required=True, help="certificate folder (holds ca.crt / ca.key)")
    p.add_argument("--cn", action="append", default=[], help="common name to issue (issue; repeatable)")
    p.add_argument("--san", action="append", default=None,
                   help="subject alternative name, e.g. DNS:router.example or IP:10.0.0.2 (repeatable; "
                        "default DNS:localhost and IP:127.0.0.1)")
    p.add_argument("--days", type=int, default=825, help="validity of issued certificates, days")


def run(args: argparse.Namespace) -> int:
    sans = tuple(args.san) if args.san else DEFAULT_SANS
    try:
        if args.action == "init":
            if not args.site:
                print("certs init needs --site", file=sys.stderr)
                return exitcodes.BAD_CONFIG
            made = issue_site(args.site, args.out, sans, args.days)
        else:
            if not args.cn:
                print("certs issue needs --cn", file=sys.stderr)
                return exitcodes.BAD_CONFIG
            made = [issue(args.out, cn, args.out, sans, args.days)[0] for cn in args.cn]
    except ConfigError as err:
        print(str(err), file=sys.stderr)
        return exitcodes.BAD_CONFIG
    except CertError as err:
        print(f"certs: {err}", file=sys.stderr)
        return exitcodes.FAILURE
    for path in made:
        print(path)
    return exitcodes.OK
