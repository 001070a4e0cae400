"""The pick cycle run by the supervisor and the tick on the simulated MK2 and its gripper (the
in-process rig: the real controller, model and planner on a simulated clock)."""

import pytest

from daemon.core.pick import FruitTarget
from daemon.core.scene import Scene
from daemon.runtime.record import iter_topic, read_records
from daemon.runtime.state import RequestError, State
from mk2spec.errors import InputError
from mk2spec.robot.kinematics import Kinematics
from tests.support.rig import SimRig


@pytest.fixture
def rig(tmp_path):
    r = SimRig(tmp_path, speedup=8)
    yield r
    r.close()


def _run(rig, names=None, timeout_s=120):
    runner = rig.sup.pick(names)
    assert runner.wait(timeout_s), f"cycle did not end: {runner.progress()}"
    return runner.progress()


def _steps(fruit: dict) -> list[str]:
    return [s["step"] for s in fruit["steps"]]


def _in_step(runner, part: str) -> bool:
    """Whether the cycle runs the step `part` now (alone, or flowing with others: "a+b")."""
    return runner.current is not None and part in runner.current[1].split("+")


def test_the_default_scene_is_picked_and_measured_within_3_percent(rig):
    p = _run(rig)
    assert p["state"] == "done" and p["picked"] == 3 and p["skipped"] == []
    assert sorted(p["order"]) == ["tomato-1", "tomato-2", "tomato-3"]
    for f in p["fruits"]:
        assert f["outcome"] == "picked" and f["attempts"] == 1
        # flowing: the arm stops only at the grasp and at the drop (daemon.core.cycle_flow)
        assert _steps(f) == ["transfer+approach", "close", "detach+retreat+to-drop", "open"]
        assert abs(f["measured_s"] / f["computed_s"] - 1) <= 0.03, f
    assert abs(p["measured_s"] / p["computed_s"] - 1) <= 0.03
    # the gripper's times are the simulated gripper's (0.25 s close, 0.15 s open), to a tick
    closes = [s["duration_s"] for f in p["fruits"] for s in f["steps"] if s["step"] == "close"]
    assert all(abs(d - 0.25) <= 0.01 for d in closes), closes
    st = rig.sup.status()
    assert st["gripper"] == "open" and st["cycle"]["state"] == "done" and st["state"] == "IDLE"
    # the arm ends where the last fruit was dropped: over the crate, gripper pointing down
    tcp, axis = Kinematics(rig.profile).tcp(rig.sup.hold_rad)
    assert abs(tcp[0] - rig.scene.drop.position_m).max() < 1e-3 and axis[0][2] < -0.999


def test_a_missed_grasp_is_retried(rig):
    rig.hal.model.gripper.miss_next(True)  # the first close finds nothing
    p = _run(rig, ["tomato-1"])
    (f,) = p["fruits"]
    assert f["outcome"] == "picked" and f["attempts"] == 2
    assert _steps(f)[:4] == ["transfer+approach", "close", "open", "close"]


def test_a_fruit_missed_twice_is_skipped_and_the_others_picked(rig):
    rig.hal.model.gripper.miss_next(True, True)
    p = _run(rig)
    assert p["state"] == "done" and p["picked"] == 2
    (skip,) = p["skipped"]
    assert skip["fruit"] == p["order"][0] and skip["reason"] == "missed 2 time(s): the gripper closed empty"
    missed = p["fruits"][0]
    # it backs out and goes to the drop without opening (it is open): the next plan starts there
    assert _steps(missed) == ["transfer+approach", "close", "open", "close", "open", "detach+retreat+to-drop"]
    assert [f["outcome"] for f in p["fruits"][1:]] == ["picked", "picked"]


def test_a_gripper_fault_is_a_fault_like_any_other(rig):
    model = rig.hal.model
    runner = rig.sup.pick(["tomato-2"])
    rig.wait(lambda: _in_step(runner, "approach"))
    model.gripper.inject_fault("GRIPPER", model.t)
    assert runner.wait(60)
    p = runner.progress()
    assert p["state"] == "fault" and rig.sup.state == State.FAULT
    assert rig.sup.fault_reason == "gripper: fault (GRIPPER)"
    assert p["fruits"][0]["outcome"] == "fault"
    rig.wait(lambda: rig.sup.at_rest)
    assert rig.sup.reset()["reset"] and rig.sup.state == State.IDLE
    assert model.gripper.state == "open"


def test_a_gripper_that_does_not_finish_in_time_faults(tmp_path):
    rig = SimRig(tmp_path, speedup=8, sim={"gripper_close_s": 3.0})
    try:
        p = _run(rig, ["tomato-1"])
        assert p["state"] == "fault"
        assert rig.sup.fault_reason == "gripper: did not close within 1.00 s (it is closing)"
    finally:
        rig.close()


def test_the_gripper_moves_only_with_the_arm_at_rest(rig):
    stored = rig.sup.plan(FruitTarget("tomato-1"))
    rig.sup.execute(stored.plan_id)
    with pytest.raises(RequestError, match=r"gripper close refused: motion p\d+ is running"):
        rig.sup.grip("close")
    rig.sup.wait_result(stored.plan_id, 60)
    assert rig.sup.grip("close")["outcome"] == "holding"


def test_pick_refuses_bad_requests_with_the_reason(rig):
    with pytest.raises(InputError, match=r"fruit 'kiwi' is not in scene 'greenhouse' \(fruits: tomato-1"):
        rig.sup.pick(["kiwi"])
    no_drop = Scene("bare", rig.scene.prisms, rig.scene.boxes, rig.scene.fruits)
    rig.sup.set_scene(no_drop, no_drop.to_dict())
    with pytest.raises(InputError, match=r"pick: scene 'bare' has no \[drop\]"):
        rig.sup.pick()


def test_a_fruit_that_slips_out_on_the_way_is_not_counted_as_picked(rig):
    model = rig.hal.model
    runner = rig.sup.pick(["tomato-1", "tomato-2"])
    rig.wait(lambda: _in_step(runner, "to-drop"))
    model.gripper.state = "empty"  # the fruit falls out of the closed fingers
    assert runner.wait(60)
    p = runner.progress()
    lost = p["fruits"][0]
    assert lost["outcome"] == "skipped" and lost["reason"] == "lost on the way to the drop: the gripper was empty there"
    assert p["fruits"][1]["outcome"] == "picked" and p["picked"] == 1


def _row() -> Scene:
    """Two fruits one behind the other on the far one's approach line."""
    from daemon.core.scene import Drop, Fruit

    return Scene(
        "row",
        fruits=(Fruit("far", (0.5349, 0.1189, 0.2)), Fruit("near", (0.45, 0.1, 0.2))),
        drop=Drop((0.0, -0.40, -0.20)),
    )


def test_a_fruit_behind_another_is_picked_once_the_other_is_gone(tmp_path):
    """Two fruits one behind the other on the approach line: the order's lower bounds put the far
    one first, but it cannot be reached while the near one hangs there; pickd defers it and picks
    it after the near one."""
    rig = SimRig(tmp_path, speedup=8, scene=_row())
    try:
        p = _run(rig)
        assert p["state"] == "done" and p["picked"] == 2, p
        assert p["order"][0] == "far"  # what the lower bounds chose
        events = [e for path in tmp_path.glob("*cycle*.mcap") for e in iter_topic(read_records(path)[0], "/events")]
        picked = [e["fruit"] for e in events if e["event"] == "fruit_picked"]
        assert [e["fruit"] for e in events if e["event"] == "fruit_deferred"] == ["far"]
        assert picked == ["near", "far"]
    finally:
        rig.close()


def test_a_fruit_not_asked_for_is_still_an_obstacle(tmp_path):
    """Picking only the far fruit of two one behind the other: the near one is still on the plant
    and in the way, so the far one is skipped with the reason, not picked through its neighbour;
    asked for in turn, both are picked (the near one is gone from the plant once picked)."""
    rig = SimRig(tmp_path, speedup=8, scene=_row())
    try:
        p = _run(rig, ["far"])
        assert p["state"] == "done" and p["picked"] == 0, p
        (skipped,) = p["skipped"]
        assert skipped["fruit"] == "far" and "fruit near" in skipped["reason"], skipped
        assert _run(rig, ["near"])["picked"] == 1
        assert _run(rig, ["far"])["picked"] == 1  # the near one is gone now
    finally:
        rig.close()
