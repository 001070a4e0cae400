import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from daemon.core.timing import (
    BANG_BANG,
    BANG_OFF_BANG,
    LINE_LIMITED,
    joint_minimum_times,
    time_path,
    time_segment,
)

UNBOUNDED = np.array([1e12])


def test_fig_1_bang_bang():
    # Delta = 5, amax = 0.1, no velocity bound: t_s = sqrt(50) = 7.07, t_f = 14.14 (eq. 12).
    seg = time_segment([0.0], [5.0], UNBOUNDED, [0.1])
    assert seg.profile == BANG_BANG
    assert seg.switch_s == pytest.approx(7.0711, abs=1e-4)
    assert seg.duration_s == pytest.approx(14.1421, abs=1e-4)
    q, qd, _ = time_path([[0.0], [5.0]], UNBOUNDED, [0.1], 0.2).sample([0.0, seg.switch_s, seg.duration_s])
    assert q[:, 0] == pytest.approx([0.0, 2.5, 5.0])
    assert qd[1, 0] == pytest.approx(0.1 * seg.switch_s)


def test_fig_2_bang_off_bang():
    # Delta = 5, vmax = 0.5, amax = 0.1: (16) fails, t_s = 5, t_f = 15 (eq. 18).
    seg = time_segment([0.0], [5.0], [0.5], [0.1])
    assert seg.profile == BANG_OFF_BANG
    assert seg.switch_s == pytest.approx(5.0)
    assert seg.duration_s == pytest.approx(15.0)
    _, qd, qdd = time_path([[0.0], [5.0]], [0.5], [0.1], 0.2).sample([2.5, 7.5, 12.5])
    assert qd[:, 0] == pytest.approx([0.25, 0.5, 0.25])
    assert qdd[:, 0] == pytest.approx([0.1, 0.0, -0.1])


def test_eq_16_boundary_makes_17_and_18_agree():
    # v^2 = a Delta: both formulas give t_f = 2 v / a.
    jt = joint_minimum_times(np.array([2.5]), np.array([0.5]), np.array([0.1]))
    assert jt.final_s[0] == pytest.approx(10.0)
    assert jt.final_s[0] == pytest.approx(2.5 / 0.5 + 0.5 / 0.1)


def test_limiting_link_and_scaling_of_the_others():
    # Joint 1 needs 2 s (bang-bang, a = 1): joint 2 moves half as far and is scaled to a = 0.5 (eq. 14).
    seg = time_segment([0, 0], [1.0, 0.5], [10.0, 10.0], [1.0, 1.0])
    assert seg.limiting_joint == 0 and seg.duration_s == pytest.approx(2.0)
    _, _, qdd = time_path([[0, 0], [1.0, 0.5]], [10.0, 10.0], [1.0, 1.0], 0).sample([0.5])
    assert qdd[0] == pytest.approx([1.0, 0.5])


def test_line_limited_when_eq_23_fails(profile):
    # MK2 joints 2 and 5: joint 2 cruises (bang-off-bang) while joint 5's low acceleration (100 deg/s^2)
    # cannot follow the scaled acceleration of eq. (21): the exact line optimum is used instead.
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    start = np.zeros(5)
    end = np.radians([0, 120, 0, 0, 60])
    seg = time_segment(start, end, v, a)
    assert seg.profile == LINE_LIMITED
    assert seg.line_cost_s > 0
    dist = np.abs(end - start)
    assert seg.path_acceleration_1_s2 == pytest.approx(min(a[dist > 0] / dist[dist > 0]))
    t = np.linspace(0, seg.duration_s, 2001)
    _, qd, qdd = time_path([start, end], v, a, 0.2).sample(t)
    assert np.max(np.abs(qdd[:, 4])) == pytest.approx(a[4])  # joint 5's bound is the active one
    assert np.all(np.abs(qd) <= v * (1 + 1e-9))


def _segments():
    dof = st.integers(1, 6)
    return dof.flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n),
            st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n),
            st.lists(st.floats(0.05, 10.0), min_size=n, max_size=n),
            st.lists(st.floats(0.05, 10.0), min_size=n, max_size=n),
        )
    )


@settings(max_examples=300, deadline=None)
@given(_segments())
def test_random_segments_respect_bounds_stay_on_the_line_and_rest_at_the_ends(seg_data):
    start, end, v, a = (np.array(x) for x in seg_data)
    assume(np.max(np.abs(end - start)) > 1e-6)
    traj = time_path([start, end], v, a, 0.2)
    seg = traj.segments[0]
    t = np.linspace(0, seg.duration_s, 1501)
    q, qd, qdd = traj.sample(t)
    assert np.all(np.abs(qd) <= v * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(qdd) <= a * (1 + 1e-9) + 1e-12)
    # On the line: q = start + s (end - start) with one s in [0, 1] for all joints, non-decreasing.
    delta = end - start
    j = int(np.argmax(np.abs(delta)))
    s = (q[:, j] - start[j]) / delta[j]
    assert np.allclose(q, start + s[:, None] * delta, atol=1e-9)
    assert np.all(np.diff(s) >= -1e-12) and s[0] == pytest.approx(0, abs=1e-12) and s[-1] == pytest.approx(1)
    assert np.allclose(qd[[0, -1]], 0, atol=1e-12)
    # Never faster than the single-joint minimum times (eq. 13).
    assert seg.duration_s >= seg.lower_bound_s * (1 - 1e-12)
    # Velocity integrates to position (the sampler is a consistent profile).
    assert np.allclose(np.trapezoid(qd, t, axis=0), delta, atol=1e-3 * max(1.0, np.max(np.abs(delta))))


@settings(max_examples=300, deadline=None)
@given(_segments(), st.floats(0.1, 5.0))
def test_time_is_max_tf_whenever_eq_22_holds(seg_data, c):
    start, end, _, a = (np.array(x) for x in seg_data)
    assume(np.max(np.abs(end - start)) > 1e-6)
    v = c * a  # eq. (22): vmax_i / amax_i = c for every link
    seg = time_segment(start, end, v, a)
    jt = joint_minimum_times(end - start, v, a)
    assert seg.profile != LINE_LIMITED
    assert seg.duration_s == pytest.approx(float(np.max(jt.final_s)), rel=1e-12)


def test_path_time_adds_settle_at_intermediate_stops_only(profile):
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    wp = np.radians([[0, -90, 90, 90, 0], [-30, -40, 90, 90, 0], [-60, -90, 90, 90, 0]])
    traj = time_path(wp, v, a, profile.settle_time_s)
    t1, t2 = (s.duration_s for s in traj.segments)
    assert traj.motion_time_s == pytest.approx(t1 + t2 + 0.2)
    assert traj.start_times_s[1] == pytest.approx(t1 + 0.2)
    q, qd, qdd = traj.sample([t1 + 0.1, traj.motion_time_s + 1.0, -1.0, t1, traj.motion_time_s])
    assert np.allclose(q[0], wp[1]) and np.allclose(qd[0], 0)  # settling at the via point
    assert np.allclose(q[1], wp[2]) and np.allclose(q[2], wp[0])
    assert np.all(qdd[[0, 1, 2, 3, 4]] == 0) and np.all(qd[[1, 2, 3, 4]] == 0)  # at rest: no feed-forward


def test_zero_length_segment_is_an_error():
    with pytest.raises(ValueError, match="start and end coincide"):
        time_segment([1.0, 2.0], [1.0, 2.0], [1, 1], [1, 1])


def test_mk2_segment_timing_is_in_the_papers_range(profile):
    # The paper's two segments took ~1.7 s each: a large MK2 motion of ~100 deg on joint 1.
    seg = time_segment(
        np.radians([0, -90, 90, 90, 0]),
        np.radians([100, -60, 60, 90, 0]),
        profile.velocity_max_rad_s,
        profile.acceleration_max_rad_s2,
    )
    assert 0.9 < seg.duration_s < 2.0
    assert seg.limiting_joint == 0
    assert seg.duration_s == pytest.approx(math.radians(100) / math.radians(150) + 150 / 290)
