"""The production install: the wheel (``pip install .``, not ``-e``) in a fresh virtual
environment, and each agent started from it, outside the source tree.

The fresh environment reuses this environment's third-party packages through a ``.pth``
line (so the test works offline and fast) and gets uavfuse itself only from the wheel
(``--no-deps``); the agents run with the source tree off ``sys.path`` (cwd elsewhere, no
``PYTHONPATH``), so they can only find the models the wheel shipped.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
import pytest

from common import exitcodes, keys
from common.bus import Bus
from common.config import load_site
from tests.conftest import ROOT, SITES, stop_process

pytestmark = pytest.mark.slow
SITE = SITES / "demo.toml"
MODELS = ROOT / "deploy" / "models"


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120, **kw)
    assert res.returncode == 0, f"{cmd}: {res.stdout[-2000:]} {res.stderr[-2000:]}"
    return res


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the uavfuse wheel installed (non-editable); yields its prefix."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for pkg in ("common", "services", "simulators"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=ignore)
    shutil.copytree(MODELS, src / "deploy" / "models", ignore=ignore)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", str(src),
          "-w", str(tmp / "dist")])
    wheel = next((tmp / "dist").glob("uavfuse-*.whl"))
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    site_dir = next(venv.glob("lib/python3*/site-packages"))
    (site_dir / "_deps_from_test_env.pth").write_text(sysconfig.get_path("purelib") + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--no-deps",
          "--no-index", "-q", str(wheel)])
    return venv


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("UAVFUSE_") and k != "PYTHONPATH"}
    return {**env, **extra}


def _status(bus: Bus, key: str, timeout_s: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = bus.query(key, timeout_s=1.0)
        if replies:
            return json.loads(replies[0].payload)
        time.sleep(0.2)
    raise AssertionError(f"no status reply on {key}")


def test_the_wheel_ships_every_model_and_runs_from_outside_the_tree(installed, tmp_path):
    shipped = installed / "share" / "uavfuse" / "models"
    expected = sorted(p.name for p in MODELS.iterdir() if p.suffix in (".onnx", ".json"))
    assert expected and sorted(p.name for p in shipped.iterdir() if p.suffix in (".onnx", ".json")) == expected
    res = _run([str(installed / "bin" / "python"), "-c",
                "import services, common.model_files as m; print(services.__file__); print(m.model_dir())"],
               cwd=tmp_path, env=_env())
    code_file, model_dir = res.stdout.split()
    assert Path(code_file).is_relative_to(installed) and Path(model_dir) == shipped


def test_installed_agents_find_their_models(installed, router, tmp_path):
    site = load_site(SITE)
    name, cam, radar = site.site.name, site.cameras[0], site.radars[0]
    uavfuse = str(installed / "bin" / "uavfuse")
    procs = [subprocess.Popen([uavfuse, "camera", "--site", str(SITE), "--camera", cam.id, "--connect", router],
                              cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True),
             subprocess.Popen([uavfuse, "radar", "--site", str(SITE), "--radar", radar.id, "--connect", router],
                              cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    shipped = installed / "share" / "uavfuse" / "models"
    try:
        with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
            for kind, sensor in (("camera", cam), ("radar", radar)):
                st = _status(bus, keys.status(name, sensor.rooftop, kind, sensor.id))
                assert st["model"] is not None, f"{kind} runs without its model: {st}"
                assert Path(st["model"]["path"]).parent == shipped, st["model"]
                assert len(st["model"]["classes"]) >= 2
    finally:
        outs = [(stop_process(p), p.stdout.read()) for p in procs]
    for code, out in outs:
        assert code == 0, out


def test_a_missing_model_is_its_own_exit_code(installed, tmp_path):
    uavfuse = str(installed / "bin" / "uavfuse")
    empty = tmp_path / "no-models"
    empty.mkdir()
    site = load_site(SITE)
    cam, radar = site.cameras[0], site.radars[0]
    dwell = tmp_path / "d.npz"
    from common.dwell_file import save_dwell
    from common.sensors import build_radar_geometry
    from simulators.radar_echo import dwell_message, synthesize_dwell

    geom = build_radar_geometry(site, radar)
    x = synthesize_dwell(radar, geom, [], 0.0, np.random.default_rng(3))
    save_dwell(dwell, dwell_message(radar, geom, x, time.time_ns(), 0))
    cases = [
        ([uavfuse, "camera", "--site", str(SITE), "--camera", cam.id, "--model", "nope.onnx"], {}),
        ([uavfuse, "camera", "--site", str(SITE), "--camera", cam.id], {"UAVFUSE_MODEL_DIR": str(empty)}),
        ([uavfuse, "radar", "--site", str(SITE), "--radar", radar.id, "--model", "nope.onnx"], {}),
        ([uavfuse, "radar", "--site", str(SITE), "--radar", radar.id], {"UAVFUSE_MODEL_DIR": str(empty)}),
        ([uavfuse, "radar", "--site", str(SITE), "--radar", radar.id], {"UAVFUSE_RADAR_MODEL": "nope.onnx"}),
        ([uavfuse, "radar", "analyze", str(dwell), "--model", "nope.onnx"], {}),
    ]
    for cmd, env in cases:
        res = subprocess.run([*cmd, "--connect", "tcp/127.0.0.1:9"] if "analyze" not in cmd else cmd,
                             check=False, cwd=tmp_path, env=_env(**env), capture_output=True, text=True, timeout=60)
        assert res.returncode == exitcodes.MODEL_MISSING, (cmd, env, res.returncode, res.stderr[-1500:])
        assert "model missing" in res.stderr and "UAVFUSE_MODEL_DIR" in res.stderr, res.stderr[-1500:]
