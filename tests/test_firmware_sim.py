import numpy as np
import pytest

from daemon.core.timing import time_path
from mk2spec.model import FAULT_WATCHDOG, Mk2Model, SimParams


def _stream(model, traj, until_s, period_s=0.004):
    """Feed the trajectory at period_s; returns per-sample (t, setpoint, state)."""
    out = []
    t = 0.0
    while t <= until_s:
        q, qd, qdd = traj.sample([t])
        model.advance_to(t)
        model.set_setpoint(q[0], qd[0], qdd[0], stamp_s=t)
        out.append((t, q[0], model.state()))
        t += period_s
    return out


SEGMENTS = [[60, 20, -30, 10, 0], [100, -30, 40, -20, 30], [-40, 10, 10, -60, 0]]


@pytest.mark.parametrize("delta_deg", SEGMENTS)
def test_settles_within_one_count_in_about_0_2_s(profile, delta_deg):
    wp = np.stack([profile.home_rad, profile.home_rad + np.radians(delta_deg)])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    model = Mk2Model(profile)
    T = traj.motion_time_s
    samples = _stream(model, traj, T + 0.6)
    goal_counts = np.round(wp[-1] / model.rad_per_count)
    settled = [
        t
        for t, _, st in samples
        if t >= T
        and np.all(np.abs(st.counts - goal_counts) <= 1)
        and np.all(np.abs(st.velocity_rad_s) < 200 * model.rad_per_count)
    ]
    settle = settled[0] - T
    assert 0.05 <= settle <= 0.35, settle
    final = samples[-1][2]
    assert np.all(np.abs(final.counts - goal_counts) <= 1) and not final.moving
    # Tracking during the line: well inside the following-error tolerance.
    err = max(np.max(np.abs(q - st.position_rad)) for t, q, st in samples if t < T)
    assert np.degrees(err) < 0.1


def test_bounds_of_eqs_3_to_5_hold_in_the_physics(profile):
    wp = np.stack([profile.home_rad, profile.home_rad + np.radians([100, -30, 40, -20, 30])])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    model = Mk2Model(profile)
    prev = model.omega.copy()
    worst_acc = np.zeros(5)
    worst_vel = np.zeros(5)
    t = 0.0
    while t < traj.motion_time_s + 0.3:
        q, qd, qdd = traj.sample([t])
        model.set_setpoint(q[0], qd[0], qdd[0])
        for _ in range(4):
            model.step()
            worst_acc = np.maximum(worst_acc, np.abs(model.omega - prev) / model.dt)
            worst_vel = np.maximum(worst_vel, np.abs(model.omega))
            prev = model.omega.copy()
        t += 0.004
    assert np.all(worst_vel <= profile.velocity_max_rad_s + 1e-12)
    assert np.all(worst_acc <= model.params.torque_headroom * profile.acceleration_max_rad_s2 + 1e-9)


def test_encoder_quantisation(profile):
    model = Mk2Model(profile)
    model.set_setpoint(profile.home_rad + 1e-3)
    model.advance_to(0.5)
    st = model.state()
    assert np.allclose(st.position_rad / model.rad_per_count, np.round(st.position_rad / model.rad_per_count))
    assert np.all(np.abs(st.true_position_rad - st.position_rad) <= model.rad_per_count)


def test_watchdog_stops_the_arm_when_setpoints_stop(profile):
    wp = np.stack([profile.home_rad, profile.home_rad + np.radians([100, 0, 0, 0, 0])])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    model = Mk2Model(profile, SimParams(watchdog_s=0.05))
    _stream(model, traj, 0.4)  # mid-line, moving fast
    assert abs(model.omega[0]) > 1.0
    t_last = model.t
    omegas = []
    while model.t < t_last + 1.5:  # the daemon has stopped sending
        model.step()
        omegas.append(model.omega[0])
    st = model.state()
    assert st.protective_stop and FAULT_WATCHDOG in st.faults and not st.moving
    # It decelerates from the speed it had, without reversing (no overshoot back and forth).
    assert min(omegas) > -0.01
    decel = np.abs(np.diff(omegas)) / model.dt
    assert decel.max() <= model.params.torque_headroom * profile.acceleration_max_rad_s2[0] + 1e-9
    assert not model.set_setpoint(st.position_rad)  # refused until reset
    assert model.reset() and model.set_setpoint(st.position_rad)


def test_blocked_joint_does_not_move(profile):
    model = Mk2Model(profile)
    model.inject.blocked.add(1)
    model.set_setpoint(profile.home_rad + np.radians([5, 5, 0, 0, 0]))
    model.advance_to(0.5)
    st = model.state()
    assert st.true_position_rad[1] == pytest.approx(profile.home_rad[1])
    assert st.true_position_rad[0] == pytest.approx(profile.home_rad[0] + np.radians(5), abs=1e-3)


def test_without_torque_headroom_the_arm_lags(profile):
    wp = np.stack([profile.home_rad, profile.home_rad + np.radians([60, 20, -30, 10, 0])])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    T = traj.motion_time_s
    errs = {}
    for headroom in (1.0, 1.2):
        samples = _stream(Mk2Model(profile, SimParams(torque_headroom=headroom)), traj, T)
        errs[headroom] = max(np.max(np.abs(q - st.position_rad)) for _, q, st in samples)
    assert errs[1.0] > 3 * errs[1.2]


def _stream_table(model, table, gap_s: tuple[float, float], with_ahead: bool, period_s=0.004):
    """Stream one line's table rows, none in the gap [t0, t1) (the host stalled); the true
    positions at every tick."""
    seg = table.segments[0]
    out = []
    for k in range(seg.rows + 60):
        t = k * period_s
        model.advance_to(t)
        if not gap_s[0] <= t < gap_s[1]:
            r = min(k, seg.rows)
            row = seg.packed[r]
            ahead = seg.packed[r + 1 : r + 1 + table.ahead_rows] if with_ahead and k < seg.rows else None
            model.set_setpoint(row[:5], row[5:10], row[10:], stamp_s=t, ahead=ahead, ahead_step_s=period_s)
        out.append(model.state().true_position_rad)
    return np.array(out)


@pytest.mark.parametrize("gap_at", [0.25, 0.5, 0.8])
def test_a_host_stall_shorter_than_the_look_ahead_leaves_the_motion_as_planned(profile, gap_at):
    """The host sends nothing for 32 ms (a stalled loop): with the look-ahead rows the drive runs
    the line as if it had streamed on; without them it extrapolates the last setpoint and the arm
    leaves the planned motion (and needs time to settle back)."""
    from daemon.rt.table import build_table

    wp = np.stack([profile.home_rad, profile.home_rad + np.radians([40, -25, 30, 50, 20])])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2, profile.arrival)
    table = build_table(traj, 0.004, ahead_s=0.040)
    t0 = round(gap_at * traj.motion_time_s / 0.004) * 0.004
    gap = (t0, t0 + 0.032)
    plain = _stream_table(Mk2Model(profile), table, (-1.0, -1.0), True)
    ahead = _stream_table(Mk2Model(profile), table, gap, True)
    extrapolated = _stream_table(Mk2Model(profile), table, gap, False)
    dev_ahead_deg = np.degrees(np.abs(ahead - plain).max())
    dev_extrapolated_deg = np.degrees(np.abs(extrapolated - plain).max())
    assert dev_ahead_deg < 1e-6, dev_ahead_deg  # the same motion, to rounding
    assert dev_extrapolated_deg > 0.1, dev_extrapolated_deg  # 0.18-0.46 deg, two encoder counts and more


def test_a_host_silent_mid_line_is_an_underrun_stop_on_the_line(profile):
    """Setpoints stop mid-line, at full speed: the drive runs the rows it holds as planned, then
    brakes along them (the rows the table added for it beyond the span) and reports UNDERRUN, not
    WATCHDOG; the arm is at rest on the line, short of its end, having tracked the plan exactly
    until the span had passed."""
    from daemon.rt.table import build_table

    wp = np.stack([profile.home_rad, profile.home_rad + np.radians([100, -40, 60, 0, 0])])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    table = build_table(traj, 0.004, ahead_s=0.040)
    seg, n = table.segments[0], table.ahead_rows
    model, planned = Mk2Model(profile), Mk2Model(profile)
    k = 60  # 0.24 s: mid-line, at speed

    def send(m, j):
        m.advance_to(j * 0.004)
        row = seg.packed[min(j, seg.rows)]
        m.set_setpoint(row[:5], row[5:10], row[10:], j * 0.004, seg.packed[j + 1 : j + 1 + n], 0.004)

    for j in range(k + 1):
        send(model, j)
        send(planned, j)
    t_last, same = model.t, []
    for j in range(k + 1, k + 250):  # 1 s more: the planned arm streams on, the other hears nothing
        model.advance_to(j * 0.004)
        send(planned, j)
        if model.t <= t_last + 0.040:
            same.append(np.abs(model.theta - planned.theta).max())
    assert model.faults == ["UNDERRUN"] and model.protective_stop
    assert max(same) < 1e-12  # the span: nothing the arm did changed
    direction = seg.delta_rad / np.linalg.norm(seg.delta_rad)
    off = model.theta - seg.start_rad
    assert np.abs(off - (off @ direction) * direction).max() < np.radians(0.05)  # on the line
    assert np.abs(model.omega).max() < 1e-3  # at rest
    assert 0 < off @ direction < seg.delta_rad @ direction  # short of the end


def test_the_paced_line_hands_over_each_line_once_its_own_bytes_are_through():
    """firmware_sim.serve.PacedLink at 9600 baud (1.04 ms a byte): lines written at once arrive one
    after another, each whole when its CR is through (the controller answers the first before the
    rest are in); output behind output waits for the line, each line due at its own last byte."""
    from firmware_sim.serve import PacedLink

    link = PacedLink(9600)
    first, second = b"SETPV A1[2] 0 -159071 143746 119515 0*2D\r", b"MOVES A1 1 6 303*05\r"
    link.arrived(first + second + b"SET", 10.0)  # a write cut mid-line: the rest comes later
    byte_s = 10.0 / 9600
    assert link.inbound_due(10.0 + len(first) * byte_s - 1e-6) == []
    assert link.inbound_due(10.0 + len(first) * byte_s) == [(pytest.approx(10.0 + len(first) * byte_s), first)]
    t2 = 10.0 + (len(first) + len(second)) * byte_s
    assert link.inbound_due(t2) == [(pytest.approx(t2), second)]
    link.arrived(b"PV A1[3] 0 0 0 0 0\r", t2)  # the line is still busy with b"SET" until then
    (_, tail), (t_rest, rest) = link.inbound_due(t2 + 1.0)
    assert tail == b"SET" and rest == b"PV A1[3] 0 0 0 0 0\r"
    assert t_rest == pytest.approx(t2 + (3 + len(rest)) * byte_s)
    frame, done = b"P" + b"0" * 46 + b"\r\n", b"Done.\r\n>\r\n"
    link.send(frame + done, 20.0)
    assert link.outbound_due(20.0 + len(frame) * byte_s) == frame
    assert link.outbound_due(20.0 + (len(frame) + 6) * byte_s) == b""  # "Done." once its LF is through
    assert link.outbound_due(20.0 + (len(frame) + len(done)) * byte_s) == done
