"""The ``uavfuse`` entry point: --version, and UAVFUSE_SITE for every service."""

import argparse
import importlib

import pytest

from services.cli import main

SERVICES = ["services.fusion.service", "services.camera.agent", "services.radar.agent", "services.ops.router"]


def test_version(capsys):
    from common.version import package_version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"uavfuse {package_version()}"
    assert package_version() != "unknown"  # the package is installed (editable here, a wheel in production)


@pytest.mark.parametrize("module", SERVICES)
def test_uavfuse_site_is_the_default_site(module, monkeypatch):
    monkeypatch.setenv("UAVFUSE_SITE", "/etc/uavfuse/site.toml")
    p = argparse.ArgumentParser()
    importlib.import_module(module).add_arguments(p)
    extra = {"services.camera.agent": ["--camera", "c"]}.get(module, [])
    assert p.parse_args(extra).site == "/etc/uavfuse/site.toml"
    assert p.parse_args([*extra, "--site", "other.toml"]).site == "other.toml"  # the flag wins
