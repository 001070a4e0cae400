"""The supervisor, the simulated MK2 and the loop together, on a simulated clock."""

import math
import re

import numpy as np
import pytest

from daemon.core.pick import FruitTarget, JointTarget
from daemon.core.scene import parse_scene
from daemon.core.timing import time_path
from daemon.rt.table import build_table
from daemon.runtime.record import iter_topic, read_records
from daemon.runtime.supervisor import RequestError, State, StoredPlan
from hal import HardwareError
from tests.support.rig import SimRig


@pytest.fixture
def rig(tmp_path):
    r = SimRig(tmp_path / "records")
    yield r
    r.close()


def _run(rig, target, seed=0):
    stored = rig.sup.plan(target, seed=seed)
    rig.sup.execute(stored.plan_id)
    rig.wait(
        lambda: (
            rig.sup.run is None and rig.sup.last_result is not None and rig.sup.last_result.plan_id == stored.plan_id
        )
    )
    return stored, rig.sup.last_result


def test_default_pick_matches_the_computed_motion(rig):
    stored, result = _run(rig, FruitTarget("tomato-1"))
    assert result.outcome == "done" and result.fault is None
    assert result.measured_s == pytest.approx(result.computed_s, rel=0.03)
    assert max(result.final_error_counts) <= 2
    assert rig.sup.state == State.IDLE
    rig.wait(lambda: read_records(result.record)[1])  # the file is finished in the background
    records, complete = read_records(result.record)
    sp, st = list(iter_topic(records, "/setpoints")), list(iter_topic(records, "/joint_states"))
    assert complete and len(sp) == len(st) > 0 and len(list(iter_topic(records, "/plan"))) == 1
    events = [e["event"] for e in iter_topic(records, "/events")]
    assert "motion_end" in events and "fault" not in events


@pytest.fixture
def paced_rig(tmp_path):
    """A rig whose clock runs at most 4x real time: a flat-out clock can race through the rest of
    the line before the test thread gets to send its stop (seen on a loaded CI machine)."""
    r = SimRig(tmp_path / "records", speedup=4.0)
    yield r
    r.close()


def test_stop_mid_motion_comes_to_rest_within_bounds_and_is_logged(paced_rig, profile):
    rig = paced_rig
    stored = rig.sup.plan(JointTarget(np.radians([100, -60, 60, 90, 0])))
    rig.sup.execute(stored.plan_id)
    rig.wait_sim(0.4)
    rig.sup.stop()
    result = rig.wait_result()
    assert result.outcome == "stopped" and rig.sup.state == State.IDLE
    rig.wait(lambda: read_records(result.record)[1])
    records, _ = read_records(result.record)
    sp = list(iter_topic(records, "/setpoints"))
    acc = np.radians([m["acceleration_deg_s2"] for m in sp])
    vel = np.radians([m["velocity_deg_s"] for m in sp])
    assert np.all(np.abs(acc) <= profile.acceleration_max_rad_s2 * (1 + 1e-6))
    assert np.all(np.abs(vel) <= profile.velocity_max_rad_s * (1 + 1e-6))
    stopping = [m for m in sp if m["phase"] == "stopping"]
    assert stopping and np.max(np.abs(stopping[0]["velocity_deg_s"])) > 10  # it was moving fast
    last = list(iter_topic(records, "/joint_states"))[-1]
    assert np.max(np.abs(last["velocity_deg_s"])) < 0.6
    events = [e["event"] for e in iter_topic(records, "/events")]
    assert "stop" in events
    # The arm rests short of the goal; a new plan starts from there.
    assert not np.allclose(rig.sup.hold_rad, stored.plan.goal_rad, atol=1e-3)


def test_blocked_joint_trips_the_following_error(rig):
    assert _fault_after(rig, [60, -60, 60, 90, 0], lambda inj: inj.blocked.add(1)).startswith(
        "following error: joint 2 is "
    )
    stored = rig.sup.plans.get(rig.sup.plans.newest(1)[0])
    assert "(limit 2.0 deg)" in rig.sup.fault_reason
    with pytest.raises(RequestError, match=r"execute refused: .*FAULT"):
        rig.sup.execute(stored.plan_id)
    with pytest.raises(RequestError, match="reset refused: the arm is not at rest"):
        rig.sup.reset()  # still decelerating along the line
    assert rig.wait_result().outcome == "fault"
    rig.hal.inject.blocked.clear()  # the freed joint now catches up with its setpoint, then rests
    rig.wait(lambda: rig.sup.at_rest and rig.sup.last_state.in_position)
    assert rig.sup.reset()["reset"] is True and rig.sup.state == State.IDLE


def test_a_stall_past_the_span_is_the_controllers_underrun_stop_on_the_path(rig):
    """The loop stalls mid-motion for longer than the span (0.2 s by default): the simulated drive
    runs what it holds, then stops along the path (UNDERRUN, not a watchdog's extrapolation), and
    the loop that comes back sees the fault."""
    stored = rig.sup.plan(JointTarget(np.radians([150, -90, 90, 90, 0])))  # 1.5 s, a second at full speed
    rig.sup.execute(stored.plan_id)
    rig.wait_sim(0.3)
    rig.loop.stop()  # the loop stalls: no setpoint leaves the daemon
    t_stall = rig.clock.now_ns()
    rig.clock.advance(150_000_000)
    assert not rig.hal.read(rig.clock.now_ns()).faults  # within the span: the drive runs on
    rig.clock.advance(1_000_000_000)
    st = rig.hal.read(rig.clock.now_ns())  # what the controller did on its own
    assert st.faults == ("UNDERRUN",)
    rig.clock.advance(1_000_000_000)
    st = rig.hal.read(rig.clock.now_ns())
    assert not st.moving  # braked to rest by itself ...
    path = stored.plan.trajectory.sample(np.arange(0.0, stored.plan.trajectory.motion_time_s, 0.001))[0]
    off_deg = np.degrees(np.abs(path - rig.hal.model.theta).max(axis=1).min())
    assert off_deg < 0.5, off_deg  # ... on the path the planner proved free
    now = rig.clock.now_ns()
    rig.controller.tick(now)  # the loop comes back and sees the fault ...
    rig.controller.after_tick(now, now, now, 0, 0, 0)  # ... and hands it on with its sample
    assert rig.sup.state == State.FAULT and "UNDERRUN" in rig.sup.fault_reason
    assert rig.clock.now_ns() > t_stall


def test_plans_for_another_scene_or_start_are_refused(rig):
    a = rig.sup.plan(FruitTarget("tomato-2"))
    b = rig.sup.plan(FruitTarget("tomato-3"))
    _run(rig, FruitTarget("tomato-2"))
    with pytest.raises(RequestError, match=r"plan p1 starts at \[0.0, -90.0, 90.0, 90.0, 0.0\] deg but the arm is at"):
        rig.sup.execute(a.plan_id)
    rig.sup.set_scene(parse_scene(rig.scene.to_dict()), rig.scene.to_dict())
    with pytest.raises(
        RequestError,
        match="plan p2 was made for scene 'greenhouse' version 1; the current scene is 'greenhouse' version 2",
    ):
        rig.sup.execute(b.plan_id)


def test_a_setpoint_beyond_a_joint_limit_faults_at_the_hal(rig, profile):
    # A hand-made trajectory that leaves the joint range: the HAL refuses it, the motion faults.
    start = rig.sup.hold_rad.copy()
    beyond = start.copy()
    beyond[1] = profile.position_max_rad[1] + math.radians(5)
    traj = time_path(np.stack([start, beyond]), profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    good = rig.sup.plan(FruitTarget("tomato-2"))
    forged = StoredPlan(
        "forged",
        type(good.plan)(**{**good.plan.__dict__, "trajectory": traj, "start_rad": start}),
        good.scene_key,
        "forged",
        build_table(traj, 1.0 / rig.sup.settings.rate_hz),
    )
    rig.sup.plans.keep(forged)
    rig.sup.execute("forged")
    rig.wait(lambda: rig.sup.state == State.FAULT)
    # Refused 40 ms before the setpoint itself would have been: in the look-ahead it came with.
    assert re.match(r"limit: setpoint look-ahead row \d+ \(\+\d+ ms\): joint 2 position 30\.", rig.sup.fault_reason)
    assert "is outside [-125.0, 30.0] deg" in rig.sup.fault_reason
    rig.wait(lambda: rig.sup.run is None)
    assert rig.hal.model.sp_pos[1] <= profile.position_max_rad[1]


def test_the_next_pick_is_planned_while_the_arm_moves(tmp_path):
    rig = SimRig(tmp_path, speedup=1.0)  # real time: the motion outlasts the planning
    try:
        _plan_next_while_moving(rig)
    finally:
        rig.close()


def _plan_next_while_moving(rig):
    first = rig.sup.plan(FruitTarget("tomato-1"))
    rig.sup.execute(first.plan_id)
    assert rig.sup.state == State.MOVING
    nxt = rig.sup.plan(FruitTarget("tomato-2"))  # starts where the current motion will end
    assert np.allclose(nxt.plan.start_rad, first.plan.goal_rad)
    with pytest.raises(RequestError, match="execute refused: the supervisor is MOVING"):
        rig.sup.execute(nxt.plan_id)
    first = rig.wait_result()
    rig.sup.execute(nxt.plan_id)
    second = rig.wait_result(first)
    assert second.plan_id == nxt.plan_id and second.outcome == "done"


def _fault_after(rig, goal_deg, inject) -> str:
    """Execute a motion with a fault injected into the simulated arm; the fault reason."""
    stored = rig.sup.plan(JointTarget(np.radians(goal_deg)))
    inject(rig.hal.inject)
    rig.sup.execute(stored.plan_id)
    rig.wait(lambda: rig.sup.state == State.FAULT)
    return rig.sup.fault_reason


def test_dead_encoder_trips_the_following_error(rig):
    reason = _fault_after(rig, [60, -60, 60, 90, 0], lambda inj: inj.dead_encoder.add(0))
    assert reason.startswith("following error: joint 1 is ")


def test_a_load_the_drive_cannot_carry_trips_the_following_error(rig, profile):
    overload = 2.0 * profile.acceleration_max_rad_s2[1]  # beyond the drive's peak torque
    reason = _fault_after(rig, [0, -60, 60, 90, 0], lambda inj: inj.load_rad_s2.__setitem__(1, overload))
    assert reason.startswith("following error: joint 2 is ")


def test_late_ticks_are_recorded_not_a_fault(tmp_path):
    """Lateness alone is no danger: the controller extrapolates across skipped ticks. Every tick
    overruns (6 ms of work at a 4 ms period): the motion still ends done, and its record shows how
    late each tick was."""
    rig = SimRig(tmp_path)
    try:
        stored = rig.sup.plan(JointTarget(np.radians([100, -60, 60, 90, 0])))
        rig.sup.execute(stored.plan_id)
        # the motion under way, then slow ticks for the rest of it (the planner's time optimization
        # made this motion ~0.75 s: from 0.2 s on it left 92 slow ticks, under the 100 asserted)
        rig.wait_sim(0.05)
        tick = rig.loop.tick
        rig.loop.tick = lambda now: (tick(now), rig.clock.advance(6_000_000))  # every tick now takes 6 ms
        result = rig.wait_result()
        rig.loop.tick = tick
        assert result.outcome == "done" and rig.sup.state == State.IDLE, result
        figures = rig.sup.loop_figures()
        assert figures.overruns >= 100 and figures.missed_deadlines >= figures.overruns
        rig.wait(lambda: read_records(result.record)[1])
        timing = [msg for msg in iter_topic(read_records(result.record)[0], "/setpoints")]
        late = [msg for msg in timing if msg["work_us"] >= 6000]
        first = next(k for k, msg in enumerate(timing) if msg["work_us"] >= 6000)
        # from the first slow tick on, every tick is recorded late, and the motion still ran on
        assert len(late) >= 20 and all(msg["work_us"] >= 6000 for msg in timing[first:-1])
        assert timing[-1]["missed"] >= len(late) - 1
    finally:
        rig.close()


def test_a_setpoint_table_at_another_period_is_refused_by_the_tick(rig):
    good = rig.sup.plan(FruitTarget("tomato-2"))
    other = StoredPlan("other", good.plan, good.scene_key, "other", build_table(good.plan.trajectory, 0.002))
    rig.sup.plans.keep(other)
    with pytest.raises(RequestError, match=r"its setpoint table has a row every 2 ms, the loop ticks every 4 ms"):
        rig.sup.execute("other")
    assert rig.sup.state == State.IDLE and rig.sup.run is None


def test_a_hardware_failure_while_in_fault_is_recovered_by_the_reset(rig, monkeypatch):
    """Latched in FAULT by something that was not the hardware's (a following error here), then
    the HAL fails every read until it is recovered (the program driver with an upload failure
    latched): the reset must recover the HAL. Left ACTIVE, it refused every reset (bench.soak)."""
    reason = _fault_after(rig, [60, -60, 60, 90, 0], lambda inj: inj.blocked.add(1))
    rig.wait(lambda: rig.sup.run is None)
    rig.hal.inject.blocked.clear()
    rig.wait(lambda: rig.sup.at_rest and rig.sup.last_state.in_position)
    read, recover, recovered = rig.hal._on_read, rig.hal._on_recover, []

    def failing_read(now_ns):
        if not recovered:
            raise HardwareError("sim: injected: every read fails until the HAL is recovered")
        return read(now_ns)

    def counted_recover():
        recovered.append(True)
        return recover()

    monkeypatch.setattr(rig.hal, "_on_read", failing_read)
    monkeypatch.setattr(rig.hal, "_on_recover", counted_recover)
    rig.wait(lambda: rig.hal.lifecycle.value == "error")  # the tick's read failed: the HAL is in ERROR
    assert rig.sup.state == State.FAULT and rig.sup.fault_reason == reason  # the first fault stays the reason
    assert rig.sup.reset()["reset"] is True and recovered and rig.sup.state == State.IDLE
