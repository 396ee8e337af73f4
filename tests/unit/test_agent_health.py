"""What doctor requires of an agent's status, and the agents' input watch (pure)."""

from services.ops.agent_health import STALL_MIN_S, InputWatch, agent_problems

MODEL = {"path": "/m/x.onnx", "classes": ["a", "b"]}


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_input_watch_stalls_after_its_periods_and_recovers():
    clock = Clock()
    w = InputWatch(1.0, clock)  # 1 Hz: stalled after 5 s without input
    assert w.stall_after_s == 5.0 and not w.check()
    clock.t += 5.1
    assert w.check() and w.newly_stalled() and not w.newly_stalled()  # one log line per stall
    assert w.status()["stalled"] and w.status()["frame_age_s"] == 5.1 and w.stalls == 1
    w.took_input()
    assert not w.check() and w.status()["inputs"] == 1
    assert InputWatch(0.1, clock).stall_after_s == STALL_MIN_S  # 10 Hz: never under the floor


def test_agent_problems():
    flowing = {"frame_age_s": 0.1, "stalled": False, "inputs": 9}
    assert agent_problems({"model": MODEL, "input": flowing}) == []
    assert "WITHOUT its model" in agent_problems({"model": None, "input": flowing})[0]
    assert "fewer than 2 classes" in agent_problems({"model": {**MODEL, "classes": ["a"]}, "input": flowing})[0]
    assert "stopped delivering" in agent_problems({"model": MODEL, "input": {**flowing, "stalled": True}})[0]
    assert "stopped delivering" in agent_problems({"model": MODEL, "input": {**flowing, "frame_age_s": 9.0}})[0]
    assert "no input section" in agent_problems({"model": MODEL})[0]
    assert "no status reply" in agent_problems(None)[0]


def test_score_check_fails_a_sensor_whose_scores_are_all_uniform():
    from services.ops.agent_health import ScoreCheck

    c = ScoreCheck(min_detections=3)
    uniform = {"helicopter": 1 / 3, "quadrotor": 1 / 3, "bird": 1 / 3}
    c.add("rad0", [uniform] * 3)
    c.add("cam0", [uniform, {"quadrotor": 0.9}, uniform])  # one informative detection is enough
    c.add("few", [uniform])                                # too few to judge
    assert list(c.problems()) == ["rad0"] and "uniform class scores" in c.problems()["rad0"]


def test_doctor_fails_a_sensor_fusion_refuses_as_late_not_only_a_stale_one():
    """Seen in the walkthrough: every message late at fusion (skewed=cam0,rad0), nothing fused, doctor green."""
    from services.ops.doctor import fusion_problems

    st = {"sensors_online": ["cam0", "rad0"], "sensors_stale": [], "stale_after_s": {"cam0": 2.0, "rad0": 2.5},
          "late": {"cam0": 120, "rad0": 69}, "clock_skew_s": {"cam0": 1.52, "rad0": 0.81},
          "clock_skew_flagged": ["cam0", "rad0"]}
    lines = fusion_problems(st)
    assert len(lines) == 2 and lines[0].startswith("cam0: arrives 1.52 s after capture") and "120 messages" in lines[0]
    assert "NTP" in lines[1] and "late_allowance_s" in lines[1]
    st.update(sensors_stale=["rad0"])  # a stale sensor is reported once, as stale
    assert [x.split(":")[0] for x in fusion_problems(st)] == ["rad0", "cam0"]
    assert fusion_problems({"sensors_online": ["cam0"], "clock_skew_flagged": []}) == []
