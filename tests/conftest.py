"""Shared fixtures: repository paths, free ports, real router processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SITES = ROOT / "deploy" / "sites"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port}")


def uavfuse_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def start_service(*args: str) -> subprocess.Popen:
    """``uavfuse ARGS...`` as a child process of the tests (output captured, merged)."""
    return subprocess.Popen(uavfuse_cmd(*args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def start_router(port: int, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen(uavfuse_cmd("router", "--listen", f"tcp/127.0.0.1:{port}", *extra),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    wait_port(port)
    return proc


def assert_stops_on_sigterm(proc: subprocess.Popen, within_s: float = 2.0) -> None:
    """SIGTERM ``proc``: it must exit with code 0 within ``within_s`` (the services' stop budget)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(within_s + 3.0) == 0
    assert time.monotonic() - t0 < within_s


def wait_alive(bus, key: str, timeout_s: float = 20.0) -> None:
    """Until a liveliness token matches ``key`` on ``bus`` (a :class:`common.bus.Bus`); TimeoutError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if bus.alive(key, timeout_s=0.5):
            return
        time.sleep(0.1)
    raise TimeoutError(f"no liveliness token at {key}")


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.fixture(scope="session")
def demo_site_path() -> Path:
    return SITES / "demo.toml"


@pytest.fixture(scope="session")
def paper_site_path() -> Path:
    return SITES / "paper.toml"


@pytest.fixture()
def router():
    """A real Zenoh router process on a free loopback port; yields the endpoint."""
    port = free_port()
    proc = start_router(port)
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop_process(proc)
