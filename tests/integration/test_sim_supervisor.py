"""The supervisor with real processes: crash reporting, group teardown, no orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from services.ops.supervisor import ChildCrashed, Supervisor, describe_exit

SLEEPER = [sys.executable, "-c", "import time\nwhile True: time.sleep(0.1)"]
# a child that ignores SIGTERM and has a grandchild in its group: must still be gone
STUBBORN = [sys.executable, "-c",
            "import signal, subprocess, sys, time\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "subprocess.Popen([sys.executable, '-c', 'import time\\nwhile True: time.sleep(0.1)'])\n"
            "print('started', flush=True)\n"
            "while True: time.sleep(0.1)"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _group_members(pgid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                if os.getpgid(int(d)) == pgid and _alive(int(d)):
                    out.append(int(d))
            except (ProcessLookupError, PermissionError):
                pass
    return out


def test_crash_is_reported_with_exit_and_log_and_the_rest_torn_down(tmp_path):
    with Supervisor(tmp_path, grace_s=1.0) as sup:
        a = sup.start("steady", SLEEPER)
        b = sup.start("crasher", [sys.executable, "-c", "import sys; print('boom: bad config'); sys.exit(2)"])
        with pytest.raises(ChildCrashed) as ei:
            for _ in range(100):
                sup.raise_if_crashed()
                time.sleep(0.05)
        assert ei.value.child.name == "crasher"
        assert "exited 2" in str(ei.value) and "boom: bad config" in str(ei.value)
    assert not _alive(a.pid) and not _alive(b.pid)


def test_stubborn_child_and_grandchild_are_killed(tmp_path):
    sup = Supervisor(tmp_path, grace_s=0.5)
    c = sup.start("stubborn", STUBBORN)
    for _ in range(100):
        if "started" in "".join(c.log_tail()):
            break
        time.sleep(0.05)
    members = _group_members(c.pid)
    assert len(members) == 2  # the child and its grandchild share the child's own group
    assert os.getpgid(c.pid) != os.getpgid(0)  # not in the supervisor's group: Ctrl-C is ours to handle
    t = time.monotonic()
    ends = sup.stop_all()
    assert time.monotonic() - t < 4.0
    assert ends["stubborn"] == "killed by SIGKILL"
    time.sleep(0.2)
    assert not any(_alive(p) for p in members)


def test_expected_exit_is_not_a_crash_but_nonzero_is(tmp_path):
    with Supervisor(tmp_path) as sup:
        sup.start("done", [sys.executable, "-c", "pass"], expect_exit=True)
        sup.start("failed", [sys.executable, "-c", "import os; os.kill(os.getpid(), 9)"], expect_exit=True)
        time.sleep(1.0)
        bad = sup.check()
        assert bad is not None and bad.name == "failed"
        assert describe_exit(bad.proc.returncode) == "killed by SIGKILL"


def test_children_die_with_a_killed_supervisor(tmp_path):
    """PR_SET_PDEATHSIG: SIGKILL of the supervisor leaves no orphan."""
    code = ("import sys, time\nfrom services.ops.supervisor import Supervisor\n"
            f"s = Supervisor({str(tmp_path)!r})\n"
            f"c = s.start('kid', {SLEEPER!r})\n"
            "print(c.pid, flush=True)\n"
            "time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    kid = int(p.stdout.readline())
    assert _alive(kid)
    p.send_signal(signal.SIGKILL)
    p.wait()
    for _ in range(50):
        if not _alive(kid):
            break
        time.sleep(0.05)
    assert not _alive(kid)
