"""The drive's arrival: a motion's last seconds within the profile's arrival bounds, so that a
drive that trails its reference while braking arrives when its setpoints end (docs/motion-core.md,
"The final settle")."""

import math
import tomllib
from dataclasses import fields, replace
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.core.smooth import build_path, time_smooth
from daemon.core.timing import direct_lower_bound_s, time_path, time_segment
from mk2spec.errors import InputError
from mk2spec.model import Mk2Model, SimParams
from mk2spec.robot.profile import parse_profile

BAND_RAD = math.radians(0.05)  # pickd's default motion.arrival_tolerance_deg


def _mk2():
    return tomllib.loads(resources.files("mk2spec.robot").joinpath("mk2.toml").read_text())


def _same(a, b) -> bool:
    """Two line timings field for field (their arrays too)."""
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def _check_shape(traj, vmax, amax, arrival, dt=2e-4):
    """Bounds at dense samples and between them (finite differences), the braking of the last z
    seconds within the arrival bounds, at rest at both ends, and the goal reached."""
    acc_arrival, z = arrival
    T = traj.motion_time_s
    t = np.arange(0.0, T + dt, dt)
    q, qd, qdd = traj.sample(t)
    assert np.all(np.abs(qd) <= vmax * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(qdd) <= amax * (1 + 1e-6) + 1e-9)
    end = (t > T - z + dt)[:, None] & (qdd * qd < 0)  # braking in the last z seconds
    assert np.all(np.abs(qdd) <= np.where(end, acc_arrival * (1 + 1e-6) + 1e-9, np.inf))
    fd = np.diff(qd, axis=0) / dt  # between the samples too
    assert np.all(np.abs(fd) <= np.where(end[1:] & end[:-1], acc_arrival * (1 + 1e-3) + 1e-6, np.inf))
    assert np.allclose(q[0], traj.waypoints_rad[0]) and np.allclose(q[-1], traj.waypoints_rad[-1], atol=1e-9)
    assert np.allclose(qd[[0, -1]], 0.0, atol=1e-9)
    assert np.max(np.abs(np.diff(q, axis=0))) <= np.max(vmax) * dt * (1 + 1e-6)  # continuous


def test_the_shipped_profile_has_the_simulated_drives_arrival(profile):
    acc, z = profile.arrival
    assert z == pytest.approx(0.08)
    # The simulated drive trails by (1 - ff) a / wn^2 while braking: at the arrival bound that lag
    # is inside the band (90% of it); joint 4 is the only joint whose own bound is above that.
    p = SimParams()
    lag = (1 - p.feedforward_inertia_ratio) * acc / p.natural_frequency_rad_s**2
    assert np.all(lag <= 0.9 * BAND_RAD * (1 + 1e-3))
    assert list(np.flatnonzero(acc < profile.acceleration_max_rad_s2)) == [3]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"arrival_time_s": None}, r"drive\.arrival_time_s: needed with the other arrival key"),
        ({"arrival_time_s": 2}, r"drive\.arrival_time_s: expected a number in \[0, 1\] s, got 2"),
        (
            {"arrival_acceleration_max_deg_s2": [290, 285, 304, 500, 100]},
            r"arrival_acceleration_max_deg_s2: joint 4 = 500 deg/s\^2 is outside \(0, 476\]",
        ),
        (
            {"arrival_acceleration_max_deg_s2": [290, 0, 304, 378, 100]},
            r"arrival_acceleration_max_deg_s2: joint 2 = 0 deg/s\^2 is outside \(0, 285\]",
        ),
    ],
)
def test_bad_arrival_keys_are_named(change, message):
    data = _mk2()
    for key, value in change.items():
        if value is None:
            del data["drive"][key]
        else:
            data["drive"][key] = value
    with pytest.raises(InputError, match=message):
        parse_profile(data)


def test_without_the_keys_the_timing_is_the_papers():
    data = _mk2()
    del data["drive"]["arrival_time_s"], data["drive"]["arrival_acceleration_max_deg_s2"]
    prof = parse_profile(data)
    assert prof.arrival is None
    wp = np.stack([prof.home_rad, prof.home_rad + [0.1, 0.0, 0.0, 1.0, 0.0]])
    seg = time_path(wp, prof.velocity_max_rad_s, prof.acceleration_max_rad_s2, 0.2, prof.arrival).segments[0]
    paper = time_segment(wp[0], wp[1], prof.velocity_max_rad_s, prof.acceleration_max_rad_s2)
    assert _same(seg, paper) and seg.arrival_s == 0


@settings(max_examples=60, deadline=None)
@given(
    delta=st.lists(st.floats(-2.5, 2.5), min_size=5, max_size=5),
    vias=st.integers(0, 2),
)
def test_lines_end_within_the_arrival_bounds(profile, delta, vias):
    """Every line's shape and bounds; only the last one changes, and it is never faster."""
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    d = np.array(delta)
    if np.max(np.abs(d)) < 1e-3:
        d[3] = 0.5
    wp = np.stack([profile.home_rad + d * k / (vias + 1) * (1 if k % 2 else 0.7) for k in range(vias + 2)])
    wp[0] = profile.home_rad
    if np.any(np.max(np.abs(np.diff(wp, axis=0)), axis=1) < 1e-6):
        return
    paper = time_path(wp, v, a, 0.2)
    traj = time_path(wp, v, a, 0.2, profile.arrival)
    for k, (ours, theirs) in enumerate(zip(traj.segments, paper.segments, strict=True)):
        if k < len(wp) - 2:
            assert _same(ours, theirs)  # a via point's settle dwell waits for the drive
        else:
            assert ours.duration_s >= theirs.duration_s - 1e-12
            assert ours.line_cost_s == pytest.approx(theirs.line_cost_s, abs=1e-9)
            s, _, _ = ours.sample_s(np.array([ours.duration_s]))
            assert s[0] == pytest.approx(1.0, abs=1e-12)
    last = replace(traj, waypoints_rad=wp[-2:], segments=traj.segments[-1:], start_times_s=np.zeros(1))
    _check_shape(last, v, a, profile.arrival)


@pytest.mark.parametrize("delta_rad", [1e-4, 1e-3, 0.01, 0.05, 0.3])
def test_short_lines_brake_at_the_arrival_bound_throughout(profile, delta_rad):
    """A line whose whole braking is shorter than z brakes at A_a from its peak (no A phase); its
    acceleration is not limited (the lag it leaves is undone by the braking that follows)."""
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    wp = np.stack([profile.home_rad, profile.home_rad + [0.0, 0.0, 0.0, delta_rad, 0.0]])
    traj = time_path(wp, v, a, 0.2, profile.arrival)
    seg = traj.segments[0]
    aa = profile.arrival[0][3]
    # accelerate at a, brake at aa: delta = v^2 / 2 (1/a + 1/aa)
    peak = math.sqrt(2 * delta_rad / (1 / a[3] + 1 / aa))
    if peak / aa <= 0.08:
        assert seg.arrival_s == pytest.approx(peak / aa)
        assert seg.duration_s == pytest.approx(peak / a[3] + peak / aa)
    _check_shape(traj, v, a, profile.arrival, dt=min(2e-4, seg.duration_s / 200))


def test_the_arrival_costs_a_joint_4_line_about_15_ms(profile):
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    wp = np.stack([profile.home_rad, profile.home_rad + [0.0, 0.0, 0.0, 1.0, 0.0]])
    paper, ours = time_path(wp, v, a, 0.2).segments[0], time_path(wp, v, a, 0.2, profile.arrival).segments[0]
    assert ours.arrival_acceleration_1_s2 == pytest.approx(math.radians(378.0))  # s over a unit delta
    assert ours.arrival_s == pytest.approx(0.08)
    assert 0.010 < ours.duration_s - paper.duration_s < 0.020
    # A line that joint 4 does not limit hard enough is the paper's.
    slow = np.stack([profile.home_rad, profile.home_rad + [1.0, 0.0, 0.0, 0.2, 0.0]])
    assert _same(time_path(slow, v, a, 0.2, profile.arrival).segments[0], time_path(slow, v, a, 0.2).segments[0])


def test_the_direct_bound_is_each_joint_alone_timed_with_its_arrival(profile):
    """direct_lower_bound_s (vectorised, closed form) = the longest one-joint line's duration."""
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    rng = np.random.default_rng(7)
    deltas = rng.uniform(-3, 3, (200, 5)) * rng.uniform(0, 1, (200, 1)) ** 3
    deltas[:5] = np.diag([0.0, 0.2, 1e-4, 2.5, 0.7])  # rows with one joint at rest
    bounds = direct_lower_bound_s(deltas, v, a, profile.arrival)
    for d, bound in zip(deltas, bounds, strict=True):
        alone = []
        for i in np.flatnonzero(np.abs(d) > 1e-12):
            e = np.zeros(5)
            e[i] = d[i]
            alone.append(time_segment(np.zeros(5), e, v, a, profile.arrival).duration_s)
        assert bound == pytest.approx(max(alone, default=0.0), rel=1e-12, abs=1e-15)
    assert np.all(bounds >= direct_lower_bound_s(deltas, v, a) - 1e-15)  # never below eq. 13


def test_smooth_motions_end_within_the_arrival_bounds(profile):
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    rng = np.random.default_rng(4)
    for _ in range(10):
        wp = profile.home_rad + rng.uniform(-0.6, 0.6, (3, 5))
        wp[:, 3] = profile.home_rad[3] + np.array([0.0, 0.9, -0.4])
        length = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        path = build_path(wp, np.array([0.0, 0.4 * length.min(), 0.0]))
        plain = time_smooth(path, v, a, 0.2)
        ours = time_smooth(path, v, a, 0.2, arrival=profile.arrival)
        assert ours.motion_time_s >= plain.motion_time_s - 1e-9
        _check_shape(ours, v, a, profile.arrival, dt=5e-4)


def _late_s(profile, traj) -> float:
    """The simulated drive followed the trajectory at 1 kHz: how long after the setpoints' end
    every joint is inside the arrival band (and stays)."""
    model = Mk2Model(profile, SimParams(), traj.waypoints_rad[0])
    goal, T, arrived = traj.waypoints_rad[-1], traj.motion_time_s, None
    for t in np.arange(0.0, T + 0.2, 1e-3):
        q, qd, qdd = traj.sample(np.array([t]))
        model.set_setpoint(q[0], qd[0], qdd[0], stamp_s=model.t)
        model.advance_to(model.t + 1e-3)
        inside = np.max(np.abs(model.counts * model.rad_per_count - goal)) <= BAND_RAD
        if t >= T:
            arrived = (arrived if arrived is not None else t) if inside else None
    assert arrived is not None
    return arrived - T


def test_the_simulated_drive_arrives_with_its_setpoints(profile):
    """Joint 4 braking at its full 476 deg/s^2 ends 0.057 deg behind and settles for ~20 ms (3%
    of a 0.65 s line); with the arrival bounds it is inside the band when the setpoints end."""
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    wp = np.stack([profile.home_rad, profile.home_rad + [0.1, -0.1, 0.1, 0.9, 0.0]])
    paper, ours = time_path(wp, v, a, 0.2), time_path(wp, v, a, 0.2, profile.arrival)
    late_paper, late_ours = _late_s(profile, paper), _late_s(profile, ours)
    assert late_paper > 0.012
    assert late_ours <= 0.004
    assert ours.motion_time_s + late_ours < paper.motion_time_s + late_paper  # and no later in all
    assert late_ours / ours.motion_time_s < 0.01
