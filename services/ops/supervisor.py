"""Process supervision for the simulated deployment: start, watch, tear down, no orphans.

Every child runs in its own session and process group (``start_new_session``), so a
terminal's Ctrl-C reaches only the supervisor, which then stops the children in reverse
start order: SIGTERM to the whole group, up to ``grace_s`` to exit, then SIGKILL to the
group. On Linux each child also gets ``PR_SET_PDEATHSIG`` = SIGTERM, so even a supervisor
killed with SIGKILL leaves no orphan behind. Children are spawned with :mod:`subprocess`
before the supervisor opens any Zenoh session (never fork after ``open()``).

A child that exits while it should be running is a crash: :meth:`Supervisor.check` returns
it with its exit code or signal and the tail of its log, and the caller tears the rest
down (:class:`ChildCrashed`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Child", "ChildCrashed", "Supervisor", "describe_exit"]

log = logging.getLogger("uavfuse.supervisor")
_PR_SET_PDEATHSIG = 1


def _pdeathsig() -> None:  # runs in the child between fork and exec: keep it tiny
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:
        pass


def describe_exit(returncode: int | None) -> str:
    """``0`` -> "exited 0"; ``-9`` -> "killed by SIGKILL"; ``None`` -> "running"."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited {returncode}"


@dataclass
class Child:
    """One supervised process."""

    name: str
    argv: list[str]
    proc: subprocess.Popen
    log_path: Path
    started_s: float
    expect_exit: bool = False  # a child that finishes on its own (playback): exit 0 is not a crash
    stdin_pipe: bool = False
    stopped: bool = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log_tail(self, n: int = 8) -> list[str]:
        try:
            with open(self.log_path, errors="replace") as f:
                return [line.rstrip("\n") for line in deque(f, maxlen=n)]
        except OSError:
            return []


class ChildCrashed(RuntimeError):
    """A child died while the deployment needed it."""

    def __init__(self, child: Child):
        self.child = child
        tail = "\n    ".join(child.log_tail())
        super().__init__(f"{child.name} (pid {child.pid}) {describe_exit(child.proc.returncode)}; "
                         f"last log lines:\n    {tail}")


@dataclass
class Supervisor:
    """Owns a set of child processes; use as a context manager so teardown always runs.

    Parameters
    ----------
    log_dir : each child's stdout and stderr go to ``log_dir/<name>.log``.
    env : extra environment for every child.
    grace_s : how long a child may take to exit after SIGTERM before SIGKILL.
    """

    log_dir: Path
    env: dict[str, str] = field(default_factory=dict)
    grace_s: float = 3.0
    children: list[Child] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.log_dir = Path(self.log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str], *, expect_exit: bool = False, stdin_pipe: bool = False,
              cwd: str | Path | None = None) -> Child:
        if any(c.name == name for c in self.children):
            raise ValueError(f"a child named {name!r} already exists")
        log_path = self.log_dir / f"{name}.log"
        logf = open(log_path, "wb")
        try:
            proc = subprocess.Popen(
                argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                start_new_session=True, preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None,
                env={**os.environ, **self.env}, cwd=cwd)
        finally:
            logf.close()
        child = Child(name, list(argv), proc, log_path, time.monotonic(), expect_exit, stdin_pipe)
        self.children.append(child)
        log.debug("started %s pid=%d: %s", name, proc.pid, " ".join(argv))
        return child

    def get(self, name: str) -> Child:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def send_line(self, name: str, line: str) -> None:
        """Write one line to a child's stdin (started with ``stdin_pipe=True``)."""
        c = self.get(name)
        c.proc.stdin.write((line.rstrip("\n") + "\n").encode())
        c.proc.stdin.flush()

    def check(self) -> Child | None:
        """The first child that died unexpectedly (or exited non-zero), else None."""
        for c in self.children:
            rc = c.proc.poll()
            if rc is None or c.stopped:
                continue
            if c.expect_exit and rc == 0:
                continue
            return c
        return None

    def raise_if_crashed(self) -> None:
        bad = self.check()
        if bad is not None:
            raise ChildCrashed(bad)

    def wait_exit(self, name: str, timeout_s: float) -> int | None:
        """Wait for a child that finishes on its own; raises :class:`ChildCrashed` if another dies."""
        c = self.get(name)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            rc = c.proc.poll()
            if rc is not None:
                return rc
            self.raise_if_crashed()
            time.sleep(0.1)
        return None

    def stop(self, name: str) -> int | None:
        """Stop one child: SIGTERM its group, wait ``grace_s``, then SIGKILL the group."""
        c = self.get(name)
        c.stopped = True
        return self._terminate([c])[0]

    def stop_all(self) -> dict[str, str]:
        """Stop every child (reverse start order); returns name -> how it ended."""
        live = [c for c in reversed(self.children)]
        for c in live:
            c.stopped = True
        self._terminate(live)
        return {c.name: describe_exit(c.proc.returncode) for c in self.children}

    def _terminate(self, children: list[Child]) -> list[int | None]:
        for c in children:
            if c.proc.poll() is None:
                _signal_group(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for c in children:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("child did not stop in %.1f s, killing: %s", self.grace_s, c.name)
                _signal_group(c.proc.pid, signal.SIGKILL)
                try:
                    c.proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    pass
            # a child's own children (if any) share its group: make sure none is left
            _signal_group(c.proc.pid, signal.SIGKILL)
            if c.proc.stdin:
                try:
                    c.proc.stdin.close()
                except OSError:
                    pass
        return [c.proc.returncode for c in children]

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)  # the child is its group's leader (start_new_session)
    except (ProcessLookupError, PermissionError):
        pass
