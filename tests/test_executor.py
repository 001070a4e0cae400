import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from daemon.core.timing import time_path
from daemon.rt.executor import Executor, Phase, ProgramExecutor, SettleTimeout
from daemon.rt.runs import band_arrival
from daemon.rt.steps import RtRun
from daemon.rt.table import build_table
from hal import JointState


@pytest.fixture
def traj(profile):
    wp = np.radians([[0, -90, 90, 90, 0], [-30, -60, 90, 90, 0], [-60, -90, 90, 90, 0]])
    return time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.settle_time_s)


def test_streams_each_line_then_holds_until_in_position(traj):
    period = 0.004
    ex = Executor(traj, period_s=period)
    ex.start(10.0)
    t1 = traj.segments[0].duration_s
    last_row = math.ceil(t1 / period) - 1
    for tau in (0.0, 0.1, round(t1 / 2 / period) * period, last_row * period):  # ticks on the loop's grid
        sp = ex.step(10.0 + tau, in_position=False)
        q, qd, qdd = traj.sample([tau])
        assert (
            sp.phase == Phase.SEGMENT and np.allclose(sp.position_rad, q[0]) and np.allclose(sp.velocity_rad_s, qd[0])
        )
    sp = ex.step(10.0 + (last_row + 1) * period, in_position=False)  # the first tick past the line's end
    assert sp.phase == Phase.SETTLE and np.allclose(sp.position_rad, traj.waypoints_rad[1])
    assert np.all(sp.velocity_rad_s == 0)
    sp = ex.step(10.0 + t1 + 0.5, in_position=False)  # still settling: hold
    assert sp.phase == Phase.SETTLE
    sp = ex.step(10.0 + t1 + 0.6, in_position=True)  # in position: the next line starts now
    assert sp.phase == Phase.SEGMENT and sp.segment == 1 and np.allclose(sp.position_rad, traj.waypoints_rad[1])
    t2 = traj.segments[1].duration_s
    ex.step(10.0 + t1 + 0.6 + t2 + 0.01, in_position=False)
    ex.step(10.0 + t1 + 0.6 + t2 + 0.2, in_position=True)
    assert ex.done and not ex.stopped


def test_settle_timeout(traj):
    ex = Executor(traj, settle_timeout_s=0.5, period_s=0.001)
    ex.start(0.0)
    ex.step(traj.segments[0].duration_s + 0.001, False)
    with pytest.raises(SettleTimeout, match="did not come in position at waypoint 2 within 0.5 s"):
        ex.step(traj.segments[0].duration_s + 0.6, False)


def _program_state(q, uploading=False, finished=False):
    from hal.base import JointState, ProgramProgress

    progress = ProgramProgress(0, None if uploading else 1_000_000_000, None, finished, uploading)
    return JointState(0, 0.0, q, np.zeros(5), np.zeros(5), False, True, (), None, progress)


def test_a_program_mode_stop_the_controller_never_confirms_ends_in_a_timeout(traj):
    """The soak found a run kept open for ever: the controller faulted, its protective stop latched,
    and the stop waited for a rest it never reported. The stop is bounded like a settle; the bound
    counts from the end of an upload the stop cut short."""
    q = traj.waypoints_rad[0]
    ex = ProgramExecutor(traj, settle_timeout_s=0.5)
    ex.stop(10.0)
    ex.follow(10.4, _program_state(q, uploading=True))  # still uploading: nothing moved yet
    ex.follow(10.8, _program_state(q))  # 0.4 s after the upload ended
    assert ex.phase == Phase.STOPPING
    with pytest.raises(SettleTimeout, match="did not report the arm at rest within 0.5 s of the stop"):
        ex.follow(11.0, _program_state(q))
    assert ex.done and ex.stopped
    ex.follow(11.1, _program_state(q))  # done: no second fault

    confirmed = ProgramExecutor(traj, settle_timeout_s=0.5)
    confirmed.stop(10.0)
    confirmed.follow(10.2, _program_state(q, finished=True))
    assert confirmed.done


def test_the_table_holds_every_tick_of_each_line_on_the_grid(traj):
    period = 0.004
    table = build_table(traj, period)
    for seg, tab in zip(traj.segments, table.segments, strict=True):
        assert tab.rows == math.ceil(seg.duration_s / period)  # every tau = k period < t^k, no more
        tau = np.arange(tab.rows) * period
        s, sd, sdd = seg.sample_s(tau)
        assert np.allclose(tab.position_rad, seg.start_rad + s[:, None] * seg.delta_rad, atol=1e-15)
        assert np.allclose(tab.velocity_rad_s, sd[:, None] * seg.delta_rad)
        assert np.allclose(tab.acceleration_rad_s2, sdd[:, None] * seg.delta_rad)
        assert (tab.rows - 1) * period < seg.duration_s <= tab.rows * period
    with pytest.raises(ValueError, match="period must be > 0 s"):
        build_table(traj, 0.0)


def test_each_tick_hands_on_the_rows_that_follow_it(traj):
    """The look-ahead: a tick streaming row k hands on rows k+1 .. k+n ([q, q', q''] each), and past
    a line's end the end held at rest, which is what the setpoints do there. n covers the span and
    the stop along the rows beyond it: a min-time line brakes at its bound, so a stop from the
    planned speed needs the whole of its braking (mk2spec.row_buffer.rows_to_brake)."""
    period = 0.004
    table = build_table(traj, period, ahead_s=0.040)
    seg = table.segments[0]
    assert 0.4 * seg.duration_s < table.brake_s <= seg.duration_s
    assert table.ahead_rows == math.ceil((0.040 + table.brake_s) / period - 1e-9)
    n = table.ahead_rows
    ex = Executor(traj, table=table)
    ex.start(0.0)
    for k in (0, 7, seg.rows - 3):
        sp = ex.step(k * period, False)
        assert sp.phase == Phase.SEGMENT and sp.ahead.shape == (min(n, seg.rows - k), 15)
        for j in range(sp.ahead.shape[0]):
            row = k + 1 + j
            if row < seg.rows:
                want = np.concatenate((seg.position_rad[row], seg.velocity_rad_s[row], seg.acceleration_rad_s2[row]))
            else:
                want = np.concatenate((seg.end_rad, np.zeros(10)))
            assert np.array_equal(sp.ahead[j], want), (k, j)
    sp = ex.step(seg.rows * period, False)  # the line is over: a hold, nothing ahead
    assert sp.phase == Phase.SETTLE and sp.ahead is None
    assert build_table(traj, period, ahead_s=0.0).ahead_rows == 0
    assert build_table(dataclasses.replace(traj, segments=()), period).ahead_rows == 0  # home from home
    with pytest.raises(ValueError, match="ahead_s must be >= 0 s"):
        build_table(traj, period, ahead_s=-0.01)


def test_the_ticks_of_a_start_lead_hold_the_first_row_and_hand_on_the_motion_to_come(traj):
    """A motion started a few ticks ahead (the link fills the drive's buffer meanwhile:
    StreamingRuns.lead_ticks): each tick before the start holds row 0 at rest, and its rows ahead
    are that rest up to the start, then the line's own rows from row 0, so the tick at the start
    hands the drive nothing it did not have; a stop then ends at once, where the arm stands."""
    period = 0.004
    table = build_table(traj, period, ahead_s=0.040)
    seg, n = table.segments[0], table.ahead_rows
    ex = Executor(traj, table=table)
    ex.start(5 * period)
    for tick in range(5):
        sp = ex.step(tick * period, False)
        wait = 4 - tick  # rows at rest between this tick and the start
        assert sp.phase == Phase.SEGMENT and np.array_equal(sp.position_rad, seg.position_rad[0])
        assert not sp.velocity_rad_s.any() and not sp.acceleration_rad_s2.any()
        assert sp.ahead.shape == (n, 15)
        assert np.array_equal(sp.ahead[:wait, :5], np.repeat(seg.position_rad[:1], wait, axis=0))
        assert not sp.ahead[:wait, 5:].any()
        assert np.array_equal(sp.ahead[wait:], seg.packed[: n - wait]), tick
    sp = ex.step(5 * period, False)  # the start: row 0, then the rows the ticks before handed on
    assert np.array_equal(sp.ahead, seg.packed[1 : 1 + n])
    ex = Executor(traj, table=table)
    ex.start(5 * period)
    ex.stop(2 * period)
    sp = ex.step(2 * period, False)
    assert ex.done and np.array_equal(sp.position_rad, seg.start_rad)
    assert sp.phase == Phase.STOPPING  # one tick of the stop: a drive holding the line drops it (halt)
    assert ex.step(3 * period, False).phase == Phase.DONE


def test_a_via_point_on_a_slowly_filled_drive_is_a_dwell_that_hands_on_the_next_line(traj):
    """`via_dwell_s` (the MK2 stream, CAN in IP mode): at a via point the arm rests for the dwell
    on the plan's clock, each tick's rows ahead are that rest up to the next line's start, then the
    line's own rows, and the line starts at the dwell's end whether or not the arm reported in
    position (the drive runs it on its own clock); a stop in the dwell is one halt tick at rest."""
    period = 0.004
    table = build_table(traj, period, ahead_s=0.040)
    first, second, n = table.segments[0], table.segments[1], table.ahead_rows
    dwell_ticks = round(traj.settle_s / period)
    ex = Executor(traj, table=table, via_dwell_s=traj.settle_s)
    ex.start(0.0)
    end = first.rows  # the first tick past the first line
    for tick in range(end, end + dwell_ticks):
        sp = ex.step(tick * period, in_position=True)  # in position early: the dwell goes on
        wait = end + dwell_ticks - tick - 1
        assert sp.phase == Phase.SETTLE and sp.segment == 0 and np.array_equal(sp.position_rad, first.end_rad)
        assert sp.ahead.shape == (n, 15) and not sp.ahead[:wait, 5:].any()
        assert np.array_equal(sp.ahead[:wait, :5], np.repeat(second.position_rad[:1], wait, axis=0))
        assert np.array_equal(sp.ahead[wait:], second.packed[: n - wait]), tick
    sp = ex.step((end + dwell_ticks) * period, in_position=False)  # not in position: it starts anyway
    assert sp.phase == Phase.SEGMENT and sp.segment == 1 and np.array_equal(sp.ahead, second.packed[1 : 1 + n])
    assert ex.segment_start_s == pytest.approx((end + dwell_ticks) * period)
    # the plan's clock: the second line starts where the computed trajectory says, to the tick
    assert abs(ex.segment_start_s - traj.start_times_s[1]) < period
    # a stop in the dwell: one halt tick at the via point, then done there
    ex = Executor(traj, table=table, via_dwell_s=traj.settle_s)
    ex.start(0.0)
    ex.step(end * period, False)
    ex.stop((end + 3) * period)
    sp = ex.step((end + 3) * period, False)
    assert sp.phase == Phase.STOPPING and np.array_equal(sp.position_rad, first.end_rad) and sp.ahead is None
    sp = ex.step((end + 4) * period, False)
    assert ex.done and np.array_equal(sp.position_rad, first.end_rad)
    # without a dwell (a drive that takes any window at once) the via point waits for in position
    ex = Executor(traj, table=table)
    ex.start(0.0)
    ex.step(end * period, False)
    assert ex.step((end + dwell_ticks + 5) * period, False).phase == Phase.SETTLE


def test_stop_decelerates_along_the_line_within_bounds(traj, profile):
    ex = Executor(traj, period_s=0.001)
    ex.start(0.0)
    seg = traj.segments[0]
    t_stop = seg.switch_s * 0.9  # near top speed
    ex.step(t_stop, False)
    ex.stop(t_stop)
    dt = 0.001
    t, qs = t_stop, []
    while not ex.done:
        sp = ex.step(t, False)
        qs.append(sp.position_rad)
        assert np.all(np.abs(sp.acceleration_rad_s2) <= profile.acceleration_max_rad_s2 * (1 + 1e-9))
        assert np.all(np.abs(sp.velocity_rad_s) <= profile.velocity_max_rad_s * (1 + 1e-9))
        t += dt
    qs = np.array(qs)
    # On the line, short of its end, at rest.
    s = (qs[:, 0] - seg.start_rad[0]) / seg.delta_rad[0]
    assert np.allclose(qs, seg.start_rad + s[:, None] * seg.delta_rad, atol=1e-12)
    assert 0 < s[-1] < 1 and np.all(np.diff(s) >= -1e-12)
    assert ex.stopped and np.allclose(ex.step(t + 1, False).velocity_rad_s, 0)
    # Braking took sd0 / A, as the line's own deceleration would.
    _, sd0, _ = seg.sample_s(np.array([t_stop]))
    assert (t - t_stop) == pytest.approx(sd0[0] / seg.path_acceleration_1_s2, abs=2 * dt)


def _state(q, sampled_ns=None, earlier=()):
    z = np.zeros(len(q))
    return JointState(
        0, 0.0, np.asarray(q, dtype=float), z, z.astype(int), True, False, (), None, None, sampled_ns, tuple(earlier)
    )


def test_an_arrival_seen_late_is_dated_by_the_samples_the_drive_took_meanwhile(profile):
    """A tick that woke late (the host stalled while the drive ran its buffer) reads the states the
    drive sampled meanwhile: the arrival is the earliest of them that, with every later one, is in
    the band, not before the reference reached the goal; a hardware without sample times keeps
    the tick's own time."""
    wp = np.radians([[0, -90, 90, 90, 0], [-30, -60, 90, 90, 0]])
    traj = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.settle_time_s)
    ex = Executor(traj, period_s=0.004)
    ex.start(1.0)
    end_ns = int(ex.reference_end_s * 1e9)
    assert ex.reference_end_s == pytest.approx(1.0 + traj.segments[0].duration_s)
    late_ns = end_ns + 150_000_000  # the tick that sees the arm 150 ms after its reference ended
    ex.step(late_ns * 1e-9, in_position=False)
    assert ex.reference_at_goal
    ctrl = SimpleNamespace(settings=SimpleNamespace(arrival_tolerance_deg=0.05))
    goal = ex.goal_rad.tolist()
    off = [g + math.radians(0.2) for g in goal]  # outside the 0.05 deg band
    near = [g + math.radians(0.03) for g in goal]  # inside it
    samples = [
        (end_ns - 2_000_000, off),
        (end_ns + 20_000_000, near),
        (end_ns + 21_000_000, off),
        (end_ns + 40_000_000, near),
        (end_ns + 41_000_000, goal),
    ]

    def arrival(st):
        run = RtRun(1, "p1", ex, np.zeros(5, dtype=int), 1_000_000_000)
        band_arrival(ctrl, run, st, late_ns, end_ns)
        return run.arrival_ns

    # the last time the arm came into the band and stayed (the excursion at +21 ms does not count)
    assert arrival(_state(goal, late_ns - 1_000_000, samples)) == end_ns + 40_000_000
    # in the band from before the reference's end: the end, never earlier
    assert arrival(_state(goal, late_ns - 1_000_000, [(end_ns - 5_000_000, goal)])) == end_ns
    assert arrival(_state(goal)) == late_ns  # no sample times: the tick's
    assert arrival(_state(off, late_ns - 1_000_000, samples)) is None  # not in the band now: not arrived
