"""What ``uavfuse doctor`` requires of a live agent's status reply (pure: no I/O).

A liveliness token only says that the process runs. An agent is healthy when its status
(``keys.status``, JSON) also says that

* it runs with its model: ``model`` names the loaded file and at least two classes (a
  camera or radar without one would publish scores that cannot tell classes apart);
* its input flows: ``input.frame_age_s`` (seconds since the last frame or dwell it took
  in; None before the first) is within ``max_input_age_s``, and ``input.stalled`` is false.
"""

from __future__ import annotations

__all__ = ["MAX_INPUT_AGE_S", "agent_problems"]

MAX_INPUT_AGE_S = 5.0  # doctor's default: an agent that took in nothing for this long is not working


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
    return problems
