"""The simulated multi-rooftop deployment: every part as its own process, over Zenoh/TCP.

:func:`run_deployment` starts, under a :class:`services.ops.supervisor.Supervisor`:

1. a Zenoh router (``uavfuse router``) on a free loopback TCP port;
2. every selected rooftop's camera agents (``uavfuse camera --source zenoh``) and radar
   agents (``uavfuse radar``), and the fusion service (``uavfuse fusion``) -- each only if its
   command is installed (:data:`services.cli.COMMANDS`); what is missing is reported;
3. the run recorder (:mod:`services.sim.recorder`) and one playback process per sensor
   (``uavfuse sim play --sensors ... --t0-from-stdin``), the simulated hardware.

Every child is spawned before the supervisor opens its own Zenoh session. The supervisor
then waits for every agent's liveliness token (and the recorder's ``ready`` line), sends
the common scenario epoch ``t0_ns`` to every playback, shows a progress bar of scenario
time, queries every status queryable at the end, and stops everything -- also on Ctrl-C or
when a child crashes (which child and why are reported).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from common import keys
from common.bus import Bus, BusUnavailable
from common.config import BusSettings
from services.sim.progress import ProgressBar
from services.ops.supervisor import ChildCrashed, Supervisor, describe_exit

__all__ = ["RunPlan", "RunResult", "free_port", "plan_run", "run_deployment"]

log = logging.getLogger("uavfuse.sim.run")
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _uavfuse(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


@dataclass
class RunPlan:
    """What a run starts: processes (name -> argv), the tokens to wait for, the playbacks."""

    endpoint: str
    rooftops: list[str]
    agents: dict[str, list[str]] = field(default_factory=dict)
    tokens: dict[str, str] = field(default_factory=dict)  # liveliness key -> process name
    playbacks: dict[str, list[str]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    truth_files: list[Path] = field(default_factory=list)
    stats_files: list[Path] = field(default_factory=list)
    console_url: str | None = None


def plan_run(scenario, run_dir: Path, port: int, rooftops: int | None = None,
             speed: float = 1.0, log_level: str = "info", without: frozenset[str] = frozenset(),
             console_listen: str | None = None) -> RunPlan:
    """Decide which processes a run starts (pure: nothing is started here).

    ``without`` leaves out agent kinds ("camera", "radar", "fusion"), e.g. to run radar only.
    ``console_listen`` (``HOST:PORT``) adds the operator console (``uavfuse console``, loopback
    operator role: the newcomer watching may acknowledge).
    """
    from services.cli import COMMANDS

    site = scenario.site
    name = site.site.name
    site_path = str(scenario.site_path)
    scen_path = str(Path(scenario.path).resolve())
    ep = f"tcp/127.0.0.1:{port}"
    with_sensors = [r.id for r in site.rooftops
                    if any(c.rooftop == r.id for c in site.cameras) or any(x.rooftop == r.id for x in site.radars)]
    roofs = with_sensors if rooftops is None else with_sensors[:max(1, rooftops)]
    plan = RunPlan(ep, roofs)
    common = ["--site", site_path, "--connect", ep, "--log-level", log_level]
    for kind, sensors, flag in (("camera", site.cameras, "--camera"), ("radar", site.radars, "--radar")):
        for s in sensors:
            if s.rooftop not in roofs:
                continue
            if kind in without:
                plan.missing.append(f"{kind} agent for {s.id} (left out: --without {kind})")
                continue
            if kind not in COMMANDS:
                plan.missing.append(f"{kind} agent for {s.id} (no `uavfuse {kind}` command installed)")
                continue
            # cameras share two cores: one onnxruntime thread each
            extra = ["--source", "zenoh", "--threads", "1"] if kind == "camera" else []
            plan.agents[f"{kind}-{s.id}"] = _uavfuse(kind, *common, flag, s.id, *extra)
            plan.tokens[keys.presence(name, s.rooftop, kind, s.id)] = f"{kind}-{s.id}"
    if "fusion" in without:
        plan.missing.append("fusion service (left out: --without fusion)")
    elif "fusion" in COMMANDS:
        plan.agents["fusion"] = _uavfuse("fusion", *common)
        plan.tokens[keys.fusion(name, "service")] = "fusion"
    else:
        plan.missing.append("fusion service (no `uavfuse fusion` command installed)")
    if console_listen:
        plan.agents["console"] = _uavfuse("console", *common, "--listen", console_listen, "--loopback-role", "operator")
        plan.console_url = f"http://localhost:{console_listen.rsplit(':', 1)[1]}/"
    for sid in [c.id for c in site.cameras if c.rooftop in roofs] + [r.id for r in site.radars if r.rooftop in roofs]:
        # one playback process per sensor, like the hardware: a slow dwell never delays a frame
        truth = run_dir / f"truth-{sid}.jsonl"
        stats = run_dir / f"playback-{sid}.json"
        plan.truth_files.append(truth)
        plan.stats_files.append(stats)
        plan.playbacks[f"play-{sid}"] = _uavfuse("sim", "play", scen_path, "--sensors", sid,
                                                 "--connect", ep, "--truth", str(truth), "--stats", str(stats),
                                                 "--speed", str(speed), "--t0-from-stdin", "--no-progress",
                                                 "--log-level", log_level)
    return plan


@dataclass
class RunResult:
    """What happened: where the files are, how every child ended, what the services said."""

    run_dir: Path
    plan: RunPlan
    t0_ns: int | None = None
    speed: float = 1.0
    recorded: Path | None = None
    exits: dict[str, str] = field(default_factory=dict)
    statuses: dict[str, dict] = field(default_factory=dict)
    crashed: str | None = None
    crashed_rc: int | None = None  # the crashed child's exit code (6: its model is missing)
    interrupted: bool = False
    startup_s: float = 0.0
    play_wall_s: float = 0.0
    cpu_s: dict[str, float] = field(default_factory=dict)  # per child: user + system CPU seconds


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU of a live process from /proc, seconds (Linux)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _wait_ready(sup: Supervisor, bus: Bus, plan: RunPlan, recorder: str, timeout_s: float, stop=None) -> bool:
    """Block until every token is alive and the recorder is ready (raises on crash or timeout).

    Returns False if ``stop`` was set while waiting.
    """
    deadline = time.monotonic() + timeout_s
    pending = dict(plan.tokens)
    recorder_ready = False
    while True:
        sup.raise_if_crashed()
        if stop is not None and stop.is_set():
            return False
        if pending:
            for key in list(pending):
                if bus.alive(key, timeout_s=0.5):
                    log.info("up: %s", pending.pop(key))
        if not recorder_ready:
            recorder_ready = any("recorder ready" in line for line in sup.get(recorder).log_tail(50))
        if not pending and recorder_ready:
            return True
        if time.monotonic() > deadline:
            waiting = sorted(pending.values()) + ([] if recorder_ready else [recorder])
            raise TimeoutError(f"not alive after {timeout_s:.0f} s: {', '.join(waiting)}")
        time.sleep(0.2)


def run_deployment(scenario, run_dir: str | Path, *, rooftops: int | None = None, speed: float = 1.0,
                   log_level: str = "info", ready_timeout_s: float = 90.0, drain_s: float = 2.0,
                   progress: bool = True, stop=None, without: frozenset[str] = frozenset(),
                   console_listen: str | None = None) -> RunResult:
    """Run the whole system on one scenario; returns a :class:`RunResult` (never leaves children)."""
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    plan = plan_run(scenario, run_dir, port, rooftops, speed, log_level, frozenset(without), console_listen)
    result = RunResult(run_dir, plan, recorded=run_dir / "recorded.jsonl", speed=speed)
    for m in plan.missing:
        log.warning("not started: %s", m)
    env = {"PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    if os.environ.get("UAVFUSE_CAMERA_MODEL"):  # children run in the run dir: a relative path would miss
        env["UAVFUSE_CAMERA_MODEL"] = str(Path(os.environ["UAVFUSE_CAMERA_MODEL"]).resolve())
    sup = Supervisor(run_dir / "logs", env=env)
    t_start = time.monotonic()
    bar = ProgressBar(f"{scenario.name}") if progress else None
    try:
        with sup:
            sup.start("router", _uavfuse("router", "--listen", plan.endpoint, "--log-level", log_level), cwd=run_dir)
            _wait_port(port, sup, 15.0)
            sup.start("recorder", [sys.executable, "-m", "services.sim.recorder", "--connect", plan.endpoint,
                                   "--site-name", scenario.site.site.name, "--out", str(result.recorded)],
                      cwd=run_dir)
            for name, argv in plan.agents.items():
                sup.start(name, argv, cwd=run_dir)
            for name, argv in plan.playbacks.items():
                sup.start(name, argv, expect_exit=True, stdin_pipe=True, cwd=run_dir)
            # every child is running: only now open this process's own session
            with Bus(BusSettings(connect=[plan.endpoint], connect_timeout_ms=5000)) as bus:
                if not _wait_ready(sup, bus, plan, "recorder", ready_timeout_s, stop):
                    result.interrupted = True
                    return result
                result.startup_s = time.monotonic() - t_start
                if plan.console_url:
                    print(f"console: {plan.console_url} (open it in a browser: the site live until the run ends)",
                          flush=True)
                time.sleep(0.5)  # let the playbacks' publishers meet the agents' subscribers
                t0 = time.time_ns() + 1_000_000_000
                result.t0_ns = t0
                for name in plan.playbacks:
                    sup.send_line(name, str(t0))
                t_play = time.monotonic()
                duration = scenario.duration_s / speed
                while True:
                    if stop is not None and stop.is_set():
                        result.interrupted = True
                        break
                    sup.raise_if_crashed()
                    done = all(sup.get(n).proc.poll() is not None for n in plan.playbacks)
                    t_s = max(0.0, (time.time_ns() - t0) / 1e9) * speed
                    if bar:
                        bar.update(min(t_s, scenario.duration_s), scenario.duration_s)
                    if done:
                        break
                    if time.monotonic() - t_play > duration + 60.0:
                        raise TimeoutError("playback did not finish")
                    time.sleep(0.25)
                result.play_wall_s = time.monotonic() - t_play
                if bar:
                    bar.close()
                    bar = None
                time.sleep(drain_s)  # the last frames through agents and fusion
                for c in sup.children:
                    cpu = _cpu_seconds(c.pid)
                    if cpu is not None:
                        result.cpu_s[c.name] = round(cpu, 2)
                result.statuses = _query_statuses(bus, scenario, plan)
            for name in ("recorder",):
                sup.stop(name)
    except ChildCrashed as err:
        result.crashed, result.crashed_rc = str(err), err.child.proc.returncode
        log.error("child crashed, tearing down: %s", err)
    except KeyboardInterrupt:
        result.interrupted = True
    except (TimeoutError, BusUnavailable) as err:
        result.crashed = str(err)
        log.error("run failed, tearing down: %s", err)
    finally:
        if bar:
            bar.close()
        result.exits = {c.name: describe_exit(c.proc.returncode) for c in sup.children}
        for f in plan.stats_files:
            if f.is_file():
                result.statuses[f"playback:{f.stem}"] = json.loads(f.read_text())
    return result


def _wait_port(port: int, sup: Supervisor, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sup.raise_if_crashed()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"router not listening on port {port}")


def _query_statuses(bus: Bus, scenario, plan: RunPlan) -> dict[str, dict]:
    """Every agent's and the fusion service's status queryable (JSON), by process name."""
    site = scenario.site
    out: dict[str, dict] = {}
    selectors = {}
    for kind, sensors in (("camera", site.cameras), ("radar", site.radars)):
        for s in sensors:
            if f"{kind}-{s.id}" in plan.agents:
                selectors[f"{kind}-{s.id}"] = keys.status(site.site.name, s.rooftop, kind, s.id)
    if "fusion" in plan.agents:
        selectors["fusion"] = keys.fusion(site.site.name, "status")
    for name, sel in selectors.items():
        try:
            replies = bus.query(sel, timeout_s=2.0)
        except Exception as err:  # a status query must not spoil the run's summary
            out[name] = {"error": str(err)}
            continue
        if not replies:
            out[name] = {"error": "no reply"}
            continue
        try:
            out[name] = json.loads(replies[0].payload)
        except ValueError:
            out[name] = {"error": "status reply is not JSON"}
    return out
