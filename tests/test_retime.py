"""The rest of a motion timed again along its own path (daemon.core.retime): the speed override's
time scaling, a pause's rest from rest, a hand-over from a moving state, and the executor's
hand-over of the rows (daemon.rt.executor.Executor.hand_over)."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.core.retime import (
    Bounds,
    PathPoint,
    check_override,
    locate,
    point_rad,
    resume_trajectory,
    retime_plan,
    retime_under_way,
)
from daemon.core.smooth import build_path, time_smooth
from daemon.core.timing import time_path
from daemon.rt.executor import Executor, Phase
from daemon.rt.table import build_table
from mk2spec.errors import InputError

WP_DEG = [[0, -90, 90, 90, 0], [40, -60, 60, 80, 20], [60, -80, 30, 100, 40], [90, -70, 50, 60, 0]]


@pytest.fixture
def smooth(profile):
    path = build_path(np.radians(WP_DEG), np.array([0.0, 0.15, 0.1, 0.0]))
    return time_smooth(path, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.settle_time_s)


@pytest.fixture
def stops(profile):
    return time_path(
        np.radians(WP_DEG), profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.settle_time_s
    )


def _distance_to_path(traj, q: np.ndarray) -> float:
    """The largest joint distance (rad) of each q from a dense sampling of the motion's path."""
    dense = traj.sample(np.linspace(0.0, traj.motion_time_s, 20000))[0]
    return float(max(np.abs(dense - p).max(axis=1).min() for p in q))


@pytest.mark.parametrize("value", [0.0, 0.04, 1.01, float("nan"), True, "0.5"])
def test_an_override_outside_its_range_is_an_error_naming_it(value):
    with pytest.raises(InputError, match=r"speed override: .*(outside \[0.05, 1.0\]|expected a number)"):
        check_override(value)


@pytest.mark.parametrize("f", [0.5, 0.2])
def test_an_override_from_rest_is_the_same_motion_slower_by_it(profile, smooth, f):
    """Velocity bounds times F, accelerations times F^2: every TOPP pass scales, t by 1/F."""
    slow = retime_plan(smooth, Bounds.of(profile, f))
    assert slow.motion_time_s == pytest.approx(smooth.motion_time_s / f, rel=1e-6)
    t = np.linspace(0.0, smooth.motion_time_s, 500)
    q_fast = smooth.sample(t)[0]
    q_slow, v_slow, _ = slow.sample(t / f)
    assert np.abs(q_slow - q_fast).max() < 1e-6  # the same place at the scaled time
    assert (np.abs(v_slow) <= f * profile.velocity_max_rad_s * 1.0001).all()


def test_the_override_of_a_line_motion_keeps_its_stops_and_settles(profile, stops):
    slow = retime_plan(stops, Bounds.of(profile, 0.5))
    moving = sum(s.duration_s for s in stops.segments)
    settles = stops.settle_s * (len(stops.segments) - 1)
    assert slow.motion_time_s == pytest.approx(2.0 * moving + settles, rel=1e-9)
    assert np.allclose(slow.waypoints_rad, stops.waypoints_rad)


@pytest.mark.parametrize("kind", ["smooth", "stops"])
def test_a_resume_runs_the_rest_of_the_same_path_from_rest(profile, smooth, stops, kind):
    traj = smooth if kind == "smooth" else stops
    at = PathPoint(0, 0.9) if kind == "smooth" else PathPoint(1, 0.4)
    here = point_rad(traj, at)
    rest = resume_trajectory(traj, at, Bounds.of(profile))
    q, v, _ = rest.sample(np.linspace(0.0, rest.motion_time_s, 3000))
    assert np.allclose(q[0], here, atol=1e-12) and np.allclose(q[-1], traj.waypoints_rad[-1], atol=1e-9)
    assert np.abs(v[0]).max() == 0.0  # from rest
    assert _distance_to_path(traj, q[::10]) < 2e-3  # on the path the plan proved free
    assert rest.motion_time_s < traj.motion_time_s


def test_locate_finds_a_point_of_the_path_and_a_line_s_parameter(smooth, stops):
    s = 1.234
    q = smooth.segments[0].path.evaluate(s)[0][0]
    assert locate(smooth, 0, q).s == pytest.approx(s, abs=1e-6)
    seg = stops.segments[2]
    assert locate(stops, 2, seg.start_rad + 0.3 * seg.delta_rad + 1e-4).s == pytest.approx(0.3, abs=1e-3)


@pytest.mark.parametrize("f", [1.0, 0.5, 0.1])
def test_under_way_the_rest_starts_with_the_motion_s_position_and_velocity_and_stays_within_the_bounds(
    profile, smooth, f
):
    t0 = 0.55 * smooth.motion_time_s
    q, qd, _, s, sd = smooth.segments[0].sample_q([t0])
    rest = retime_under_way(smooth, PathPoint(0, float(s[0])), float(sd[0]), Bounds.of(profile, f))
    q1, qd1, _, _, _ = rest.segments[0].sample_q([0.0])
    assert np.abs(q1 - q).max() < 1e-12 and np.abs(qd1 - qd).max() < 1e-9
    t = np.linspace(0.0, rest.motion_time_s, 6000)
    _, v, a, _, _ = rest.segments[0].sample_q(t)
    assert (np.abs(v) <= profile.velocity_max_rad_s * 1.001).all()
    assert (np.abs(a) <= profile.acceleration_max_rad_s2 * 1.001).all()  # the brake: the joints' own bounds
    late = t > 0.6 * rest.motion_time_s
    assert (np.abs(v[late]) <= f * profile.velocity_max_rad_s * 1.001).all()
    if f == 1.0:  # no override: the rest of the optimum is the optimum of the rest
        assert rest.motion_time_s == pytest.approx(smooth.motion_time_s - t0, rel=0.01)


def test_the_executor_hands_over_at_its_row_with_the_rows_ahead_composed(profile, smooth):
    period = 0.004
    table = build_table(smooth, period)
    ex = Executor(smooth, table=table)
    ex.start(0.0)
    seg = table.segments[0]
    row = 200
    rest = retime_under_way(smooth, PathPoint(0, float(seg.s[row])), float(seg.sd_1_s[row]), Bounds.of(profile, 0.5))
    rest_table = build_table(rest, period)
    assert ex.hand_over(0, row, rest, rest_table, now_s=row * period) is not None  # that row is being streamed
    assert ex.hand_over(0, row, rest, rest_table, now_s=150 * period) is None
    sp = ex.step(150 * period, False)  # before it: this line's rows up to the row, then the new motion's
    n = table.ahead_rows
    assert np.array_equal(sp.ahead[: row - 151], seg.packed[151:row])
    assert np.array_equal(sp.ahead[row - 151 :], rest_table.segments[0].packed[: n - (row - 151)])
    sp = ex.step(row * period, False)  # at it: the new motion's first row
    assert np.allclose(sp.position_rad, rest_table.segments[0].position_rad[0])
    assert ex.handed_over_s == pytest.approx(row * period)
    sp = ex.step((row + 10) * period, False)
    assert np.allclose(sp.position_rad, rest_table.segments[0].position_rad[10]) and sp.phase == Phase.SEGMENT
    done_s = row * period + rest_table.segments[0].rows * period
    assert ex.step(done_s, True).phase == Phase.SETTLE and ex.reference_at_goal
    assert np.allclose(ex.goal_rad, smooth.waypoints_rad[-1])


def test_a_hand_over_plan_leaves_along_the_motion_and_is_free_under_dense_sampling(profile):
    """daemon.core.handover: from a moving state the new path starts with the motion's own
    velocity, reaches the new goal at rest, keeps the bounds, and every sample of it is free of
    the scene (python-fcl's contact at 2000 configurations)."""
    from pathlib import Path

    import daemon.core.scenes as scenes
    from daemon.core.handover import plan_handover
    from daemon.core.pick import JointTarget, PickPlanner
    from daemon.core.scene import load_scene

    planner = PickPlanner(profile, load_scene(Path(scenes.__file__).parent / "greenhouse.toml"))
    first = planner.plan(np.radians([0, -90, 90, 90, 0]), JointTarget(np.radians([100, -60, 60, 90, 0]))).trajectory
    q, qd, _ = first.sample([0.55])
    speed = float(np.linalg.norm(qd[0]))
    new_goal = np.radians([60.0, -70.0, 70.0, 60.0, 20.0])
    plan = plan_handover(planner, q[0], qd[0] / speed, speed * speed, JointTarget(new_goal), Bounds.of(profile))
    traj = plan.trajectory
    q1, v1, _ = traj.sample([0.0])
    assert np.abs(q1[0] - q[0]).max() < 1e-12 and np.abs(v1[0] - qd[0]).max() < 1e-9
    t = np.linspace(0.0, traj.motion_time_s, 2000)
    qs, vs, acc = traj.sample(t)
    assert np.abs(qs[-1] - new_goal).max() < 1e-9
    assert (np.abs(vs) <= profile.velocity_max_rad_s * 1.001).all()
    assert (np.abs(acc) <= profile.acceleration_max_rad_s2 * 1.001).all()
    assert np.linalg.norm(vs[5:-5], axis=1).min() > 0.0  # it flows: no stop on the way
    assert all(planner.world.contact(qq) is None for qq in qs)
