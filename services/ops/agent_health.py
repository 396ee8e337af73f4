"""What ``uavfuse doctor`` requires of a live agent's status reply (pure: no I/O).

A liveliness token only says that the process runs. An agent is healthy when its status
(``keys.status``, JSON) also says that

* it runs with its model: ``model`` names the loaded file and at least two classes (a
  camera or radar without one would publish scores that cannot tell classes apart);
* its input flows: ``input.frame_age_s`` (seconds since the last frame or dwell it took
  in, or since start-up before the first) is within ``max_input_age_s``, and
  ``input.stalled`` (the agent's own verdict, :class:`InputWatch`: no input for
  ``STALL_PERIODS`` of its configured periods, at least ``STALL_MIN_S``) is false.
"""

from __future__ import annotations

import time

__all__ = ["MAX_INPUT_AGE_S", "STALL_MIN_S", "STALL_PERIODS", "InputWatch", "ScoreCheck", "agent_problems"]

MAX_INPUT_AGE_S = 5.0  # doctor's default: an agent that took in nothing for this long is not working
STALL_PERIODS = 5.0    # an agent's input is stalled after this many of its configured periods without input ...
STALL_MIN_S = 2.0      # ... and at least this long


class InputWatch:
    """When an agent last took in a frame or dwell, and whether its input has stalled.

    Parameters
    ----------
    period_s : the sensor's configured input period (``1 / fps``, ``1 / dwell_rate_hz``), seconds.
    clock : monotonic clock, seconds (a test passes its own).
    """

    def __init__(self, period_s: float, clock=None):
        self._clock = clock or time.monotonic
        self.stall_after_s = max(STALL_MIN_S, STALL_PERIODS * float(period_s))
        self._last_s = self._clock()  # start-up counts as the last input: a source never delivering stalls too
        self.inputs = 0
        self.stalls = 0  # times the input went from flowing (or start-up) to stalled
        self._stalled = False

    def took_input(self) -> None:
        self._last_s = self._clock()
        self.inputs += 1
        self._stalled = False

    def check(self) -> bool:
        """True when no input came for longer than ``stall_after_s``."""
        return self._clock() - self._last_s > self.stall_after_s

    def newly_stalled(self) -> bool:
        """True once per stall (for one log line), False while flowing or already reported."""
        if self.check() and not self._stalled:
            self._stalled = True
            self.stalls += 1
            return True
        return False

    def status(self) -> dict:
        """``input`` of the agent's status: ``frame_age_s``, ``stalled``, ``stall_after_s``, ``inputs``, ``stalls``."""
        return {"frame_age_s": round(self._clock() - self._last_s, 3), "stalled": self.check(),
                "stall_after_s": self.stall_after_s, "inputs": self.inputs, "stalls": self.stalls}


class ScoreCheck:
    """Whether each sensor's detections tell classes apart, over doctor's listening window.

    A detection's class scores are informative when two or more classes differ by at least
    ``spread`` (the fusion's own threshold for "uniform"), or one class alone is scored at
    0.5 or more. A sensor with ``min_detections`` or more and none informative fails: its
    model is missing or wrong, or every target it saw was below its micro-Doppler SNR gate.
    """

    def __init__(self, spread: float = 0.02, min_detections: int = 10):
        self.spread, self.min_detections = spread, min_detections
        self.seen: dict[str, list[int]] = {}  # sensor -> [detections, informative]

    def add(self, sensor_id: str, class_scores: list[dict]) -> None:
        book = self.seen.setdefault(sensor_id, [0, 0])
        for scores in class_scores:
            v = [float(x) for x in (scores or {}).values()]
            book[0] += 1
            book[1] += (len(v) >= 2 and max(v) - min(v) >= self.spread) or (len(v) == 1 and v[0] >= 0.5)

    def problems(self) -> dict[str, str]:
        """sensor -> why its scores cannot tell classes apart (only sensors that fail)."""
        return {s: f"all {n} detections have uniform class scores: they cannot tell classes apart (model "
                   "missing or wrong, or every target below its micro-Doppler SNR gate)"
                for s, (n, good) in self.seen.items() if n >= self.min_detections and good == 0}


def agent_problems(status: dict | None, max_input_age_s: float = MAX_INPUT_AGE_S) -> list[str]:
    """Every problem doctor sees in one agent's status reply (empty: healthy).

    Parameters
    ----------
    status : the decoded JSON status reply, or None when the agent did not answer.
    max_input_age_s : seconds without a frame (camera) or dwell (radar) that count as stopped.
    """
    if status is None:
        return ["no status reply (an agent older than this doctor, or a stuck one)"]
    problems = []
    model = status.get("model")
    if not isinstance(model, dict) or not model.get("path"):
        problems.append("running WITHOUT its model: class scores would be uniform")
    elif len(model.get("classes") or []) < 2:
        problems.append(f"model {model.get('path')} has fewer than 2 classes: scores cannot tell classes apart")
    inp = status.get("input")
    if not isinstance(inp, dict):
        problems.append("status has no input section: cannot tell whether frames flow")
    else:
        age = inp.get("frame_age_s")
        if inp.get("stalled") or not isinstance(age, (int, float)) or age > max_input_age_s:
            problems.append(f"no input for {age} s ({inp.get('inputs', '?')} taken in since start): "
                            "its source stopped delivering")
    return problems
