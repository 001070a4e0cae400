"""The drive's interpolation buffer (mk2spec.row_buffer): rows in, the reference out on the
drive's clock, and a stop along the rows' path when it runs dry."""

import math

import numpy as np
import pytest

from mk2spec.row_buffer import RowBuffer, brake_rate, brake_rows, rate_terms, rows_to_brake, stop_room

AMAX = np.radians([290.0, 285.0, 304.0, 476.0, 100.0])
STEP = 0.004


def _line_rows(v_deg_s, seconds, q0=None):
    """Rows of a line cruising at v (no acceleration), STEP apart."""
    v = np.radians(np.asarray(v_deg_s, dtype=float))
    q0 = np.zeros(5) if q0 is None else q0
    n = int(round(seconds / STEP))
    tau = np.arange(n)[:, None] * STEP
    return np.hstack((q0 + v * tau, np.tile(v, (n, 1)), np.zeros((n, 5))))


def _arc_rows(seconds, radius_rad=0.6, w=2.0):
    """Joints 1 and 2 on a circle at angular rate w: a curved path, as a smooth motion has."""
    n = int(round(seconds / STEP))
    t = np.arange(n) * STEP
    rows = np.zeros((n, 15))
    rows[:, 0], rows[:, 1] = radius_rad * np.cos(w * t), radius_rad * np.sin(w * t)
    rows[:, 5], rows[:, 6] = -radius_rad * w * np.sin(w * t), radius_rad * w * np.cos(w * t)
    rows[:, 10], rows[:, 11] = -radius_rad * w * w * np.cos(w * t), -radius_rad * w * w * np.sin(w * t)
    return rows


def _run(buf, until_s, dt=0.001):
    out, t = [], 0.0
    while t <= until_s + 1e-12:
        out.append((t, *buf.reference(t, dt)))
        t += dt
    return out


def _run_dry(rows, until_s):
    """The rows written at once and nothing more: run until `until_s`; the drive must have braked to
    rest. (t, q, q') of every 1 ms sample."""
    buf = RowBuffer(AMAX)
    buf.write(0.0, STEP, rows, now_s=0.0)
    samples = _run(buf, until_s)
    assert buf.braking and buf.at_rest
    return tuple(np.array([s[i] for s in samples]) for i in range(3))


def test_rows_play_back_on_the_drives_clock_and_a_write_replaces_the_future():
    rows = _line_rows([20, 0, 0, 0, 0], 0.1)
    buf = RowBuffer(AMAX)
    buf.write(0.0, STEP, rows, now_s=0.0)
    q, v, a = buf.reference(0.006, 0.001)  # half way between rows 1 and 2: carried by row 1's q'
    assert np.allclose(q[0], math.radians(20) * 0.006) and not q[1:].any() and np.allclose(v, rows[0, 5:10])
    assert buf.fill_s(0.0) == pytest.approx(0.1 - STEP)
    faster = _line_rows([40, 0, 0, 0, 0], 0.3, q0=rows[5, :5])
    buf.write(5 * STEP, STEP, faster, now_s=0.004)  # from row 5 on: the new rows
    assert buf.rows.shape[0] == 5 + len(faster) - 1  # row 0 is past (t = 4 ms is in row 1)
    q, v, _ = buf.reference(0.030, 0.001)
    assert np.allclose(v[0], math.radians(40)) and buf.restarts == 0
    buf.write(0.5, 0.002, rows, now_s=0.01)  # another step: does not join, starts over (counted)
    assert buf.restarts == 1 and buf.t0_s == 0.5


def test_a_tail_at_rest_holds_it_when_the_rows_run_out():
    rows = _line_rows([20, 0, 0, 0, 0], 0.05)
    rows[-1, 5:] = 0.0
    buf = RowBuffer(AMAX)
    buf.write(0.0, STEP, rows, now_s=0.0)
    samples = _run(buf, 0.5)
    assert not buf.braking
    assert np.allclose(samples[-1][1], rows[-1, :5]) and not samples[-1][2].any()


def test_running_dry_on_a_line_stops_on_it_before_the_last_row_within_the_bounds():
    """A cruising line whose rows stop coming: the reference runs as planned while the rows left
    suffice to stop, then brakes along the line (every joint in proportion), at rest by the last
    row, no joint past its acceleration bound."""
    v = np.array([120.0, -60.0, 100.0, 50.0, 30.0])
    rows = _line_rows(v, 0.5)
    t, q, qd = _run_dry(rows, 0.8)
    direction = np.radians(v) / np.linalg.norm(np.radians(v))
    off_line = q - np.outer(q @ direction, direction)
    assert np.abs(off_line).max() < 1e-9
    assert np.all(q @ direction <= rows[-1, :5] @ direction + 1e-12)  # never past the rows held
    acc = np.diff(qd, axis=0) / 0.001
    assert np.all(np.abs(acc) <= AMAX * 1.001 + 1e-9)
    # the brake begins as late as the rows allow: what braking needs, from the end
    start = t[np.argmax(np.any(np.abs(qd - np.radians(v)) > 1e-9, axis=1))]
    need = rows_to_brake(rows, STEP, AMAX)
    assert need == pytest.approx(np.max(np.radians(np.abs(v)) / (2 * AMAX)), abs=2 * STEP)
    assert abs((rows.shape[0] - 1) * STEP - start - need) < 3 * STEP


def test_running_dry_on_a_curve_stops_on_the_curve():
    """A smooth motion's curve (an arc here): the brake slows along the rows, not along the
    tangent, so the arm comes to rest on the path that was proved free."""
    _, q, qd = _run_dry(_arc_rows(0.6), 1.2)
    radius = np.hypot(q[:, 0], q[:, 1])
    assert np.abs(radius - 0.6).max() < 1e-3  # within ~0.06 deg of the arc (the rows' own pieces)
    acc = np.diff(qd, axis=0) / 0.001
    assert np.all(np.abs(acc[:, :2]) <= AMAX[:2] * 1.05)


def test_at_full_speed_no_room_is_left_where_the_plan_already_brakes_at_the_bound():
    rows = np.zeros((2, 15))
    rows[:, 0] = 0.0
    rows[:, 5] = 1.0  # joint 1 moving at 1 rad/s
    rows[0, 10] = -AMAX[0]  # braking at its bound: nothing left to brake harder with
    rows[1, 10] = 0.0
    p, r = rate_terms(rows, AMAX)
    rates = [brake_rate(p[k], r[k], 1.0) for k in range(2)]  # at sigma' = 1
    assert rates[0] == pytest.approx(0.0) and rates[1] == pytest.approx(AMAX[0])
    assert brake_rate(p[0], r[0], 0.25) == pytest.approx(0.75 * AMAX[0])  # slower: room again


def _bang_bang_rows(a_deg_s2, half_s):
    """A rest-to-rest line: joint 1 accelerates at a for half_s, then decelerates at a (eqs. 11-12)."""
    a = math.radians(a_deg_s2)
    n = int(round(2 * half_s / STEP))
    t = np.arange(n + 1) * STEP
    acc = np.where(t < half_s, a, -a)
    vel = np.where(t < half_s, a * t, a * (2 * half_s - t))
    pos = np.where(t < half_s, 0.5 * a * t * t, a * half_s**2 - 0.5 * a * (2 * half_s - t) ** 2)
    rows = np.zeros((n + 1, 15))
    rows[:, 0], rows[:, 5], rows[:, 10] = pos, vel, acc
    rows[-1, 5:] = 0.0
    return rows


def test_a_stop_where_the_plan_already_decelerates_at_the_bound_uses_the_room_a_lower_speed_leaves():
    """Braking from the switch of a bang-bang line at the bound: at sigma' = 1 its rows leave no
    room (the plan brakes at the bound), but the brake lowers sigma' first, and at sigma'^2 = x the
    plan's own deceleration takes only x of the bound. The stop needs much less than the rest of
    the motion, and the drive, its rows cut there, stops on the line within the bound."""
    amax = AMAX[0]
    rows = _bang_bang_rows(math.degrees(amax) * 0.9, 0.3)
    switch = int(round(0.3 / STEP))
    need = brake_rows(rows, STEP, AMAX)
    assert need[switch] < 0.8 * (rows.shape[0] - switch), need[switch]  # 53 of the 76 rows left
    assert need[5] <= 4  # slow near the start: a short stop
    cut = rows[: switch + need[switch] + 2].copy()  # the rows the stop from the switch needs, and a row
    _, q, qd = _run_dry(cut, 1.0)
    assert np.all(q[:, 0] <= cut[-1, 0] + 1e-12) and not q[:, 1:].any()  # on the line, never past it
    acc = np.diff(qd[:, 0]) / 0.001
    assert np.all(np.abs(acc) <= amax * 1.001 + 1e-9)


def test_the_drive_holds_its_rows_through_a_stall_of_what_the_host_said_a_stop_needs():
    """The host's forward pass (brake_rows) and the drive's backward one (stop_room) agree: rows up
    to k + need[k] let the drive run row k at the planned speed, fewer make it brake there."""
    rows = _bang_bang_rows(250.0, 0.3)
    need = brake_rows(rows, STEP, AMAX)
    for k in (10, 40, 75, 100):
        held = rows[: k + need[k] + 1]
        assert stop_room(held, STEP, AMAX)[k] >= 1.0 - 1e-9, k
        short = rows[: k + need[k] - 2]
        assert stop_room(short, STEP, AMAX)[k] < 1.0, k


def _start_rows(rest_s, accel_s, a_deg_s2=200.0):
    """At rest for rest_s, then joint 1 accelerating at a from rest for accel_s, STEP apart."""
    n_rest, n_acc = int(round(rest_s / STEP)), int(round(accel_s / STEP))
    a = math.radians(a_deg_s2)
    rows = np.zeros((n_rest + n_acc, 15))
    tau = np.arange(n_acc) * STEP
    rows[n_rest:, 0], rows[n_rest:, 5], rows[n_rest:, 10] = 0.5 * a * tau**2, a * tau, a
    return rows


def test_the_start_gate_holds_a_start_whose_rows_a_stall_would_run_dry_then_runs_it_late():
    """The host stalled in the start's lead: rows at rest for 0.05 s, then only 0.06 s of the
    motion. Ungated, the arm starts on time and runs dry (UNDERRUN); gated for a 0.2 s stall, it
    waits at its last row at rest, the buffer's time slipping in whole steps, and once the host
    sends the rest it runs the same rows that much later, never braking."""
    rows = _start_rows(0.05, 0.6)
    short = int(round(0.11 / STEP))
    ungated = RowBuffer(AMAX)
    ungated.write(0.0, STEP, rows[:short], 0.0)
    _run(ungated, 0.3)
    assert ungated.braking  # the old start: dry at low speed

    buf = RowBuffer(AMAX)
    buf.start_need_s = 0.2
    buf.write(0.0, STEP, rows[:short], 0.0)
    held = _run(buf, 0.3)
    assert not buf.braking and buf.start_holds == 1
    assert all(np.all(q == 0.0) and np.all(v == 0.0) for _, q, v, _ in held)  # at rest all along
    assert buf.slip_s == pytest.approx(0.3 - 0.05 + STEP, abs=STEP)  # since the last row at rest
    buf.write(short * STEP, STEP, rows[short:], 0.3)  # the host is back: the rest of the motion
    slip, t = buf.slip_s, 0.3
    while t < 0.6:
        t += 0.001
        q, v, _ = buf.reference(t, 0.001)
    assert not buf.braking and buf.slip_s >= slip and buf.slip_s == buf.slip_steps * STEP  # whole steps
    slip = buf.slip_s  # ran as planned, late by the slip
    k = int(math.floor((t - slip) / STEP + 1e-9))
    tau = t - slip - k * STEP
    assert q[0] == pytest.approx(rows[k, 0] + rows[k, 5] * tau + 0.5 * rows[k, 10] * tau**2, abs=1e-12)


def test_a_start_with_the_span_held_is_not_gated_and_the_slip_is_taken_back_at_rest():
    """A start whose rows cover the stall and the stop is not held (no cost without a stall); a
    slipped motion that ends at rest rejoins the clock once the rows up to it are the same rest."""
    rows = _start_rows(0.05, 0.3)
    buf = RowBuffer(AMAX)
    buf.start_need_s = 0.2
    whole = np.vstack((rows, np.tile(np.concatenate((rows[-1, :5], np.zeros(10))), (10, 1))))  # then at rest
    buf.write(0.0, STEP, whole, 0.0)
    _run(buf, 0.2)
    assert buf.start_holds == 0 and buf.slip_s == 0.0

    late = RowBuffer(AMAX)
    late.start_need_s = 0.2
    late.write(0.0, STEP, whole[:20], 0.0)
    _run(late, 0.1)
    assert late.slip_s > 0.0
    late.write(20 * STEP, STEP, whole[20:], 0.1)
    t = 0.1
    while t < 0.6:
        t += 0.001
        q, v, _ = late.reference(t, 0.001)
    assert late.slip_s == 0.0 and np.all(v == 0.0) and q[0] == pytest.approx(whole[-1, 0])


def _halted(rows, halt_at_s, until_s, writes=()):
    """Rows written whole, the host's halt asked for at `halt_at_s` (the buffer time of its tick,
    asked for one tick of 4 ms earlier): (t, q, q') of every 1 ms sample, and the buffer."""
    buf = RowBuffer(AMAX)
    buf.write(0.0, STEP, rows, now_s=0.0)
    out, t = [], 0.0
    while t <= until_s + 1e-12:
        if abs(t - (halt_at_s - STEP)) < 5e-4:
            assert buf.halt(halt_at_s)
        for at, w in writes:
            if abs(t - at) < 5e-4:
                buf.write(at, STEP, w, now_s=t)
        out.append((t, *buf.reference(t, 0.001)))
        t += 0.001
    return (*(np.array([s[i] for s in out]) for i in range(3)), buf)


def test_a_halt_brakes_along_a_line_from_its_row_at_the_bound_and_holds_without_a_fault():
    """The operator's stop on a drive with a buffer: the brake begins at the row the host named
    (the path as planned up to there), slows along the line (every joint in proportion) with the
    limiting joint at its bound, comes to rest well before the rows held run out, and then holds:
    the buffer is one row at rest, and takes the host's rows again."""
    v = np.array([120.0, -60.0, 100.0, 50.0, 30.0])
    rows = _line_rows(v, 0.8)
    t, q, qd, buf = _halted(rows, 0.1, 0.6)
    direction = np.radians(v) / np.linalg.norm(np.radians(v))
    assert np.abs(q - np.outer(q @ direction, direction)).max() < 1e-9
    assert np.allclose(qd[t < 0.1 - 1e-9], np.radians(v))  # as planned up to the halt's row
    acc = np.diff(qd, axis=0) / 0.001
    assert np.all(np.abs(acc) <= AMAX * 1.001 + 1e-9)
    limiting = np.argmax(np.radians(np.abs(v)) / AMAX)
    assert np.abs(acc[:, limiting]).max() == pytest.approx(AMAX[limiting], rel=1e-3)
    stop_s = np.max(np.radians(np.abs(v)) / AMAX)  # the limiting joint's own stop from its speed
    at_rest = t[np.argmax(~np.any(qd, axis=1))]
    assert at_rest == pytest.approx(0.1 + stop_s, abs=0.002)
    expected = rows[0, :5] + np.radians(v) * (0.1 + 0.5 * stop_s)  # the line's stop from v at the bound
    assert np.allclose(q[-1], expected, atol=np.radians(0.01))
    assert not buf.braking and not buf.halting and buf.halts == 1 and buf.take_halt_end()
    assert not buf.take_halt_end()  # told once
    assert buf.rows.shape[0] == 1 and buf.resting_at(0.6) is not None
    hold = np.concatenate((q[-1], np.zeros(10)))
    buf.write(buf.t0_s + STEP, STEP, np.tile(hold, (3, 1)), now_s=0.6)  # the host's hold joins it
    assert buf.restarts == 0 and np.allclose(buf.reference(0.61, 0.001)[0], q[-1])


def test_a_halt_on_a_curve_stays_on_the_curve_and_drops_the_rows_written_meanwhile():
    rows = _arc_rows(1.0)
    replaced = _arc_rows(1.0, radius_rad=0.3)  # written while the brake runs: dropped, counted
    t, q, qd, buf = _halted(rows, 0.2, 0.8, writes=[(0.22, replaced[60:])])
    assert np.abs(np.hypot(q[:, 0], q[:, 1]) - 0.6).max() < 1e-3
    acc = np.diff(qd, axis=0) / 0.001
    assert np.all(np.abs(acc[:, :2]) <= AMAX[:2] * 1.05)
    assert buf.writes_in_halt == 1 and buf.halts == 1 and not np.any(qd[-1])


def test_a_halt_at_rest_keeps_the_arm_there_and_drops_the_motion_ahead():
    """Asked for while the arm rests before a motion's first moving row (the start's gate, a via
    point): nothing moves, the motion ahead is gone."""
    rest = np.zeros((30, 15))
    rows = np.vstack((rest, _line_rows([50, 0, 0, 0, 0], 0.3)))
    t, q, qd, buf = _halted(rows, 0.05, 0.4)
    assert not np.any(qd) and np.allclose(q, 0.0) and buf.halts == 1 and buf.rows.shape[0] == 1


def test_a_halt_is_refused_while_a_brake_runs_and_with_no_rows():
    assert not RowBuffer(AMAX).halt(0.0)
    t, q, qd = _run_dry(_line_rows([100, 0, 0, 0, 0], 0.2), 0.5)
    buf = RowBuffer(AMAX)
    buf.write(0.0, STEP, _line_rows([100, 0, 0, 0, 0], 0.2), now_s=0.0)
    _run(buf, 0.3)
    assert buf.braking and not buf.halt(0.3)  # an UNDERRUN's brake: not a halt, its fault stays
