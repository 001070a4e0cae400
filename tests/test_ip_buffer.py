"""Interpolated position mode's pieces, pure: position records to rows (mk2spec.records), the
drive's clock locked to the host's ticks (mk2spec.tick_clock), the host's record queue
(hal.record_queue) and the simulated drives' ring of records (firmware_sim.record_ring)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.record_ring import RecordRing
from hal.record_queue import RecordQueue
from hal.row_feed import RowUpdate
from mk2spec import canopen as co
from mk2spec.records import rows_from_records
from mk2spec.tick_clock import TickClock

H = 0.016  # a record every 4 SYNC periods of 4 ms


def _bang_bang(t, a=5.0, switch=0.1):
    """Accelerate at a until `switch`, then decelerate at a: positions, velocities, accelerations."""
    t = np.asarray(t, dtype=float)
    up = t < switch
    q = np.where(up, 0.5 * a * t * t, 0.5 * a * switch**2 + a * switch * (t - switch) - 0.5 * a * (t - switch) ** 2)
    v = np.where(up, a * t, a * switch - a * (t - switch))
    return q, v, np.where(up, a, -a)


@pytest.mark.parametrize("sub", [1, 4])
def test_rows_from_records_are_exact_on_a_quadratic_piece(sub):
    t = np.arange(8) * H
    q = np.column_stack((0.3 + 0.7 * t + 1.1 * t * t, -2.0 * t * t))
    rows = rows_from_records(q, H, sub)
    assert rows.shape == ((len(t) - 1) * sub + 1, 6)
    tr = np.arange(rows.shape[0]) * H / sub
    inner = slice(sub, -(sub + 1))  # the end segments lean on a record continued linearly
    assert np.allclose(rows[inner, 0], 0.3 + 0.7 * tr[inner] + 1.1 * tr[inner] ** 2, atol=1e-12)
    assert np.allclose(rows[inner, 2], 0.7 + 2.2 * tr[inner], atol=1e-9)  # q' of joint 1
    assert np.allclose(rows[inner, 4], 2.2, atol=1e-6) and np.allclose(rows[inner, 5], -4.0, atol=1e-6)


def test_an_acceleration_switch_between_records_costs_at_most_its_bound():
    """Catmull-Rom through the records of a bang-bang profile: within 0.041 |jump| h^2 of it."""
    a = 5.0  # rad/s^2: the jump at the switch is 2a
    for switch in (0.1, 0.1 + H / 3, 0.1 + H / 2):
        t_rec = np.arange(16) * H
        rows = rows_from_records(_bang_bang(t_rec, a, switch)[0][:, None], H, 16)
        t_row = np.arange(rows.shape[0]) * H / 16
        err = np.abs(rows[16:-16, 0] - _bang_bang(t_row, a, switch)[0][16:-16])
        assert err.max() <= 0.041 * 2 * a * H * H
        assert err.max() > 0.0 if switch != 0.1 else True


def test_a_tail_of_equal_records_is_a_row_at_rest_and_the_head_has_no_acceleration():
    q = np.array([[0.0], [0.01], [0.03], [0.05], [0.05]])
    for sub in (1, 4):
        rows = rows_from_records(q, H, sub)
        assert np.all(rows[-1, 1:] == 0.0)  # the buffer holds it (mk2spec.row_buffer)
        assert rows[0, 1] == pytest.approx(0.01 / H)
    assert rows_from_records(q, H, 1)[0, 2] == 0.0  # the parabola through a record continued linearly
    held = rows_from_records(q, H, 1, before_rad=np.array([0.0]))
    assert held[0, 1] == pytest.approx(0.01 / (2 * H)) and held[0, 2] == pytest.approx(0.01 / H**2)


def test_the_tick_clock_takes_the_earliest_arrival_and_runs_through_a_stall():
    c = TickClock(0.004, 240, offset=1, creep=0.0)
    assert c.on_tick(1, 10.0) == 0
    c.on_tick(2, 10.0061)  # late by 2.1 ms: the phase stays
    assert c.origin_s == pytest.approx(10.0)
    c.on_tick(3, 10.0075)  # early against the phase: the host's tick came sooner than any before
    assert c.origin_s == pytest.approx(9.9995)
    # 1.3 s without a tick (325 periods, more than the counter's 240): the own clock names it
    t = 9.9995 + 328 * 0.004 + 0.0003
    assert c.on_tick(328 % 240 + 1, t) == 328
    assert c.tick_at(t) == pytest.approx(328.075) and c.time_of(328) == pytest.approx(9.9995 + 328 * 0.004)
    assert c.unwrap(328 % 240 + 1 + 100, t, behind=40) == 428 and c.unwrap(328 % 240 + 1 - 30, t, behind=40) == 298


def test_the_tick_clock_creeps_after_a_drive_whose_clock_runs_fast():
    c = TickClock(0.004, 240, offset=1, creep=50e-6)
    c.on_tick(1, 0.0)
    for n in range(1, 2500):  # 10 s of ticks that the drive's clock sees 20 ppm late
        c.on_tick(n % 240 + 1, n * 0.004 * (1 + 20e-6))
    assert c.origin_s == pytest.approx(2499 * 0.004 * 20e-6, abs=2e-6)


def _window(first_tick, q, v, step_ns=4_000_000):
    d = q.shape[1]
    rows = np.hstack((q, v, np.zeros_like(q)))
    assert rows.shape[1] == 3 * d
    return RowUpdate(first_tick * step_ns, step_ns, rows)


def test_the_record_queue_puts_the_grid_rows_the_rest_on_both_ends_and_the_nearest_first():
    rq = RecordQueue(4, 4_000_000, 1)
    n = 11  # ticks 5..15: a motion from rest at tick 5 to rest at tick 15
    q = np.linspace(0.0, 1.0, n)[:, None]
    v = np.full((n, 1), 0.1)
    v[0] = v[-1] = 0.0
    rq.put(_window(5, q, v), 0, whole=True)
    assert len(rq) == 5
    got = rq.take(2)
    assert [k for k, _ in got] == [4, 8] and got[0][1][0] == 0.0 and got[1][1][0] == pytest.approx(0.3)
    rest = rq.take(10)
    assert [k for k, _ in rest] == [12, 16, 20] and rest[0][1][0] == pytest.approx(0.7)
    assert rest[1][1][0] == rest[2][1][0] == 1.0  # the tail at rest on the next two grid ticks


def test_a_hold_repeated_every_tick_is_not_sent_again_and_a_shorter_window_cuts_the_future():
    rq = RecordQueue(4, 4_000_000, 1)
    hold = np.array([[0.5]])
    rq.put(_window(9, hold, np.zeros((1, 1))), 0, whole=True)
    first = [k for k, _ in rq.take(10)]
    assert first == [8, 12, 16]
    for tick in (10, 11):
        rq.put(_window(tick, hold, np.zeros((1, 1))), 0, whole=True)
        assert len(rq) == 0, tick
    rq.put(_window(12, hold, np.zeros((1, 1))), 0, whole=True)
    assert [k for k, _ in rq.take(10)] == [20]  # only the new grid tick
    rq.put(_window(13, hold, np.zeros((1, 1))), 0, whole=True)
    assert len(rq) == 0
    # a window that reaches only tick 12 while the drive holds records to 20: its last cuts there
    rq.put(_window(12, np.array([[0.5]]), np.array([[0.2]])), 0, whole=False)
    assert [k for k, _ in rq.take(10)] == [12]


def test_the_drives_ring_turns_records_into_rows_replaces_from_a_record_and_bridges_one_hole():
    rpc = np.array([1e-4, 1e-4])
    b = RecordRing(2, 0.004, 4, rpc)
    b.enabled = [True, True]
    written = []
    b.clock.on_tick(1, 100.0)  # tick 0 at t = 100 s

    def commit(tick_now, records):
        for axis in (0, 1):
            for tick, counts in records:
                if not (axis == 1 and tick == 12 and len(records) > 3):  # one frame of axis 2 lost
                    b.stage(axis, tick % 240 + 1, counts + axis)
        b.commit(100.0 + tick_now * 0.004, lambda first, step, rows: written.append((first, step, rows)))

    commit(0, [(k, 10 * k) for k in range(0, 28, 4)])
    first, step, rows = written[-1]
    assert first == pytest.approx(100.0) and step == 0.004 and rows.shape == (25, 6)
    assert rows[12, 1] == pytest.approx((12 * 10 + 1) * 1e-4)  # the hole at tick 12 bridged by its neighbours
    assert np.allclose(rows[:, 2], 10 * 1e-4 / 0.004)  # a line: constant velocity
    assert b.fill_records(100.0 + 2 * 0.004) == 5
    # a positioned write at tick 16: the future from there replaced, the rows from two records before
    commit(2, [(16, 100), (20, 100), (24, 100)])
    first, _, rows = written[-1]
    assert first == pytest.approx(100.0 + 8 * 0.004)  # from two records before the first one changed
    assert rows[-1, 2] == 0.0 and rows[-1, 0] == pytest.approx(100e-4)  # at rest at the end
    assert b.fill_records(100.0 + 2 * 0.004) == 5
    b.stage(0, 3, 50)  # tick 2: not on the grid of records
    b.stage(0, 236 % 240 + 1, 50)  # tick 236 reads as -4 (a record 228 ticks ahead is past the 200 allowed)
    commit(8, [])
    assert b.counters["records_off_grid"] == 1 and b.counters["records_late"] == 1
    assert b.fill_records(100.0 + 8 * 0.004) == 4  # neither erased the future


def test_records_of_an_axis_whose_buffer_is_cleared_are_refused():
    b = RecordRing(1, 0.004, 4, np.array([1e-4]))
    b.clock.on_tick(1, 0.0)
    b.stage(0, 1, 5)  # not enabled (0x60C4 sub 6 = 0): refused
    b.commit(0.0, lambda *a: pytest.fail("no rows from a cleared buffer"))
    assert b.fill_records(0.0) == 0
    with pytest.raises(ValueError, match="7 ticks a record does not divide the counter's 240"):
        RecordRing(1, 0.004, 7, np.array([1e-4]))
    assert co.IP_AHEAD_TICKS + co.IP_BEHIND_TICKS == co.SYNC_COUNTER_MAX and math.isclose(H, 4 * 0.004)


def test_a_start_the_host_stalled_through_runs_late_from_the_tail_at_rest_it_went_on_from():
    """The serial controller's ring with the start's gate (mk2spec.row_buffer): the arm rests on a
    tail at rest (records 0..8 equal), the host stalls through the motion's start and then sends the
    records after that tail, 40 ticks late. They are not refused: the buffer's time slips back to
    the tail's first record, and the motion's rows run from there; a record that does not go on
    from the tail (a gap) is late as before; records of the same rest (the host's hold after a
    stall over a motion's end: slipped, the host read its states against the motion's rows, 25 deg
    off) extend the tail and slip nothing, and a motion that comes after them, one record a tick
    as the line carries them, still runs late from the tail."""
    from mk2spec.row_buffer import RowBuffer

    rpc = np.array([1e-4])
    for gap, rest, one_by_one in (
        (False, False, False),
        (True, False, False),
        (False, True, False),
        (False, False, True),
    ):
        ring = RecordRing(1, 0.005, 4, rpc, 256, 0, 40)
        ring.enabled = [True]
        buf = RowBuffer(np.array([5.0]))
        buf.start_need_s = 0.2
        ring.clock.on_tick(0, 100.0)
        for k in (0, 4, 8):
            ring.stage(0, k, 50)
        ring.commit(100.0, lambda first, step, rows, b=buf: b.write(first, step, rows, 100.0), buf)
        buf.reference(100.0, 0.0)
        assert buf.resting_at(100.3) is not None
        now = 100.0 + 60 * 0.005  # tick 60: the motion's records from tick 12 (or 16) arrive only now
        ring.clock.on_tick(60, now)
        for k in range(16 if gap else 12, 48, 4):
            ring.stage(0, k, 50 if rest or (one_by_one and k < 20) else 50 + (k - 8) ** 2)
            if one_by_one:  # the lead's rows at rest first (12, 16), then the motion's
                ring.commit(now, lambda first, step, rows, b=buf, t=now: b.write(first, step, rows, t), buf)
        ring.commit(now, lambda first, step, rows, b=buf, t=now: b.write(first, step, rows, t), buf)
        if one_by_one:
            assert buf.slip_s == pytest.approx((60 - 12) * 0.005) and ring.counters["records_late"] == 0
        elif rest:
            assert buf.slip_s == 0.0 and ring.counters["records_late"] == 0
        elif gap:
            assert buf.slip_s == 0.0 and ring.counters["records_late"] > 0
        else:
            assert buf.slip_s == pytest.approx((60 - 4) * 0.005) and ring.counters["records_late"] == 0
            assert buf.fill_s(now) == pytest.approx((44 - 4) * 0.005, abs=0.005)  # to its last record
