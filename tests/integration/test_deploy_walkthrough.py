"""deploy/README's walkthrough, secure mode, its key steps as written (issue 14).

The one-rooftop lab site (``deploy/sites/paper.toml``: one camera, one radar) stands in for
the demo's three rooftops so that the whole chain fits two cores: its ``[bus]`` replaced by
``deploy/secure/bus-secure.toml`` as step 3 says, ``config validate`` before and after
``certs init``, ``deploy acl``, then every process started by its systemd unit's own
``ExecStart`` line (read from ``deploy/systemd/``, the environment the unit and
``uavfuse.env.example`` set), the simulated hardware (``sim play``) feeding the agents, and
``doctor`` as the operator's ``ops`` identity: green, then red for a missing identity and for
an agent that stops.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import exitcodes
from tests.conftest import ROOT, free_port, stop_process, wait_port
from tests.integration.test_security import without_bus_tables

pytestmark = pytest.mark.slow
SYSTEMD = ROOT / "deploy" / "systemd"
UAVFUSE = f"{sys.executable} -m services.cli"


def _cli(*args: str, env: dict | None = None, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, check=False, env={**_base_env(), **(env or {})})


def _base_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("UAVFUSE_")}
    return {**env, "PYTHONPATH": str(ROOT)}


def _exec_start(unit: str, instance: str = "") -> str:
    """The unit's ExecStart command, with this checkout's uavfuse and the instance name."""
    line = next(x for x in (SYSTEMD / unit).read_text().splitlines() if x.startswith("ExecStart="))
    return line.removeprefix("ExecStart=").replace("/opt/uavfuse/.venv/bin/uavfuse", UAVFUSE).replace("%i", instance)


def _unit(unit: str, log: Path, env: dict, instance: str = "", replace: tuple[str, str] = ("", "")) -> subprocess.Popen:
    cmd = _exec_start(unit, instance).replace(*replace) if replace[0] else _exec_start(unit, instance)
    with open(log, "w") as f:  # systemd expands ${VAR} and $VAR from the environment: so does bash
        return subprocess.Popen(["bash", "-c", f"exec {cmd}"], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                                env={**_base_env(), **env})


def _paste_secure_bus(site_text: str, etc: Path, endpoint: str) -> str:
    secure = (ROOT / "deploy/secure/bus-secure.toml").read_text()
    return without_bus_tables(site_text) + "\n" + secure.replace("/etc/uavfuse", str(etc)).replace("tls/router.example.net:7447",
                                                                                     endpoint)


def test_walkthrough_secure_lab_site_doctor_green_then_red(tmp_path):
    etc, var, logs = tmp_path / "etc", tmp_path / "var", tmp_path / "logs"
    for d in (etc, var, logs):
        d.mkdir()
    port = free_port()
    site = etc / "site.toml"
    lab = (ROOT / "deploy/sites/paper.toml").read_text()
    # the shared 2-core test box adds 0.5-1.5 s between capture and fusion (agents at load ~10): with the
    # site's 0.5 s every message is refused as late, which doctor now (rightly) fails
    lab = re.sub(r"(?m)^late_allowance_s = .*$", "late_allowance_s = 3.0", lab)
    site.write_text(_paste_secure_bus(lab, etc, f"tls/127.0.0.1:{port}"))
    # step 3 as written: validating before the certificates exist names the missing step
    res = _cli("config", "validate", str(site))
    assert res.returncode == exitcodes.BAD_CONFIG and "uavfuse certs init" in res.stdout + res.stderr, res
    assert _cli("certs", "init", "--site", str(site), "--out", str(etc / "certs"), "--san", "IP:127.0.0.1").returncode == 0
    assert _cli("deploy", "acl", "--site", str(site), "--out", str(etc / "acl.json")).returncode == 0
    res = _cli("config", "validate", str(site))
    assert res.returncode == 0, res.stdout + res.stderr
    certs = etc / "certs"

    def ident(cn: str) -> dict:
        return {"UAVFUSE_SITE": str(site), "UAVFUSE_TLS_CERT": str(certs / f"{cn}.crt"),
                "UAVFUSE_TLS_KEY": str(certs / f"{cn}.key")}

    scenario = etc / "scenario.toml"
    text = (ROOT / "deploy/scenarios/paper-good-short.toml").read_text()
    for pattern, value in ((r"^site = .*$", 'site = "site.toml"'), (r"^duration_s = .*$", "duration_s = 90.0"),
                           (r"^camera_fps = .*$", "camera_fps = 2.0"), (r"^end_s = 12.0$", "end_s = 90.0")):
        text = re.sub(f"(?m){pattern}", value, text)
    scenario.write_text(text)
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["router"] = _unit("uavfuse-router.service", logs / "router.log", {
            "UAVFUSE_SITE": str(site), "UAVFUSE_ROUTER_LISTEN": f"tls/0.0.0.0:{port}",
            "UAVFUSE_ROUTER_ARGS": f"--acl {etc / 'acl.json'}"})
        wait_port(port, timeout_s=30)
        procs["fusion"] = _unit("uavfuse-fusion.service", logs / "fusion.log", ident("fusion"),
                                replace=("/var/lib/uavfuse", str(var)))
        procs["cam0"] = _unit("uavfuse-camera@.service", logs / "cam0.log",
                              {**ident("rooftop-lab"), "UAVFUSE_CAMERA_SOURCE": "zenoh"}, "cam0")
        procs["rad0"] = _unit("uavfuse-radar@.service", logs / "rad0.log", ident("rooftop-lab"), "rad0")
        with open(logs / "sim.log", "w") as f:
            procs["sim"] = subprocess.Popen([sys.executable, "-m", "services.cli", "sim", "play", str(scenario),
                                             "--no-progress"], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                                            env={**_base_env(), **ident("simulator")})
        green, tries = None, []
        deadline = time.monotonic() + 75
        while time.monotonic() < deadline:  # agents load their models, then frames must be flowing
            res = _cli("doctor", "--site", str(site), "--listen", "3", env=ident("ops"))
            tries.append(res.stdout)
            if res.returncode == 0:
                green = res
                break
            for name, p in procs.items():
                assert p.poll() is None, f"{name} exited {p.returncode}: {(logs / f'{name}.log').read_text()[-2000:]}"
            time.sleep(2)
        assert green is not None, "doctor never green:\n" + "\n---\n".join(tries[-2:])
        assert "doctor: all checks passed" in green.stdout
        print(f"\ndoctor green after {len(tries)} run(s):\n{green.stdout}")
        # red: the operator forgot the ops identity
        res = _cli("doctor", "--site", str(site), "--listen", "1", env={"UAVFUSE_SITE": str(site)})
        assert res.returncode == exitcodes.BAD_CONFIG and "UAVFUSE_TLS_CERT" in res.stdout, res.stdout
        # red: a radar that stops
        stop_process(procs.pop("rad0"))
        res = _cli("doctor", "--site", str(site), "--listen", "1", env=ident("ops"))
        assert res.returncode == exitcodes.CHECK_FAILED and "[MISS] radar rad0" in res.stdout, res.stdout
    finally:
        for p in procs.values():
            stop_process(p)
    router_log = (logs / "router.log").read_text()
    assert "transport to itself" not in router_log, router_log[-2000:]
    assert "router up" in router_log and "acl=on" in router_log
