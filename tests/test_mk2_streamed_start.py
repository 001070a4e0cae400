"""The controller's streamed start (`MOVES name i j ms STREAM`, docs/mk2-protocol.md): a motion
runs while its later points are still coming, and a point that comes too late stops the arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mk2spec import protocol as wire
from mk2spec.spline import needed_at_s
from tests.test_mk2_controller import Bench, _path, _strip

N = 16


def _points(bench, seg, n=N) -> np.ndarray:
    t = np.linspace(0.0, seg.duration_s, n)
    s, _, _ = seg.sample_s(t)
    return np.rint((seg.start_rad + s[:, None] * seg.delta_rad) / bench.profile.rad_per_count)


def _setpv(bench, i: int, counts) -> list:
    return bench.cmd(_strip(wire.setpv("A", i + 1, counts)))


def _start(bench, seg, held: int) -> tuple[np.ndarray, int]:
    pts = _points(bench, seg)
    assert bench.cmd(f"DIMP A {N}") == [wire.Done()]
    for i in range(held):
        assert _setpv(bench, i, pts[i]) == [wire.Done()]
    ms = math.ceil(seg.duration_s * 1000)
    assert bench.cmd(_strip(wire.moves("A", 1, N, ms, stream=True))) == [wire.Done()]
    return pts, ms


@pytest.fixture
def seg():
    return _path(Bench().profile, [40, -60, 70, 90, 0]).segments[0]


def test_a_streamed_motion_is_the_motion_uploaded_whole(seg):
    """Points sent while the arm runs, just before the spline needs each and two of them out of
    order (a line resent after a checksum refusal comes behind the ones in flight): the arm moves
    exactly as when every point was there before the MOVES."""
    whole, streamed = Bench(), Bench()
    pts = _points(whole, seg)
    assert whole.cmd(f"DIMP A {N}") == [wire.Done()]
    for i, c in enumerate(pts):
        assert _setpv(whole, i, c) == [wire.Done()]
    ms = math.ceil(seg.duration_s * 1000)
    assert whole.cmd(f"MOVES A 1 {N} {ms}") == [wire.Done()]
    _start(streamed, seg, 4)
    h = ms / 1000 / (N - 1)
    order = [4, 5, 7, 6, *range(8, N)]
    t0 = streamed.t
    sent, trace_whole, trace_streamed = 0, [], []
    while streamed.t - t0 < seg.duration_s + 0.5:
        while sent < len(order) and streamed.t - t0 >= min(needed_at_s(q, h) for q in order[sent:]) - 0.03:
            assert _setpv(streamed, order[sent], pts[order[sent]]) == [wire.Done()]
            sent += 1
        for b, trace in ((whole, trace_whole), (streamed, trace_streamed)):
            b.run(0.01)
            st = b.poll()
            arrived = st.arrived_ms - st.started_ms if st.arrived_ms != wire.NO_TIME else None
            trace.append((st.counts, st.status, arrived))
    assert sent == len(order)
    assert trace_streamed == trace_whole  # every count, status bit and the arrival stamp
    assert trace_whole[-1][2] is not None and not trace_whole[-1][1] & wire.ST_FAULT


def test_a_late_point_stops_the_arm_and_latches_late_point(seg):
    """Five points held: the spline is defined for 3 intervals. At that instant the controller
    stops along the direction of motion (as for its host watchdog) and latches LATE POINT until a
    RESET at rest."""
    bench = Bench()
    _, ms = _start(bench, seg, 5)
    h = ms / 1000 / (N - 1)
    t0 = bench.t
    bench.run(3 * h - 0.004, poll_every_s=0.05)
    st = bench.poll()
    assert st.fault == 0 and st.status & wire.ST_MOVING
    bench.run(0.006)
    st = bench.poll()
    assert st.fault == 7 and st.status & (wire.ST_FAULT | wire.ST_PROTECTIVE_STOP) and st.fault_name == "LATE POINT"
    moving_at = np.array(st.counts)
    bench.run(1.0, poll_every_s=0.05)
    st = bench.poll()
    assert not st.status & wire.ST_MOVING and st.fault == 7
    rest = np.array(st.counts) * bench.profile.rad_per_count
    s = float(np.dot(rest - seg.start_rad, seg.delta_rad) / np.dot(seg.delta_rad, seg.delta_rad))
    assert 0.0 < s < 0.5 and np.any(np.array(st.counts) != moving_at)  # stopped early on, after braking
    assert np.max(np.abs(rest - (seg.start_rad + s * seg.delta_rad))) < math.radians(0.1)  # on the line
    (err,) = bench.cmd(_strip(wire.setpv("A", 6, [0] * 5)))  # a point after the stop: a plain SETPV
    assert err == wire.Done()
    (err,) = bench.cmd(f"MOVES A 1 5 {ms}")
    assert isinstance(err, wire.ErrorLine) and err.text == "LATE POINT: FAULT LATCHED, RESET FIRST"
    assert bench.cmd("RESET") == [wire.Done()] and bench.poll().fault == 0
    assert bench.t - t0 > 3 * h


def test_a_point_in_use_or_too_fast_is_refused_and_a_stop_ends_where_the_points_do(seg):
    bench = Bench()
    pts, ms = _start(bench, seg, 6)
    (err,) = _setpv(bench, 2, pts[2])
    assert isinstance(err, wire.ErrorLine) and err.text == "POINT A[3] IN USE BY A RUNNING MOTION"
    jump = pts[6] + np.array([0, 0, 20000, 0, 0])
    (err,) = _setpv(bench, 6, jump)
    assert isinstance(err, wire.ErrorLine) and err.text.startswith("TOO FAST: axis 3 needs ")
    assert bench.ctl.queue.motions[0].spline.held == 6  # not taken
    assert _setpv(bench, 6, pts[6]) == [wire.Done()] and bench.ctl.queue.motions[0].spline.held == 7
    bench.run(0.2, poll_every_s=0.05)
    assert bench.cmd("A") == [wire.Done()]  # on its path while the points last, then synchronised
    bench.run(0.8, poll_every_s=0.05)
    st = bench.poll()
    assert not st.status & (wire.ST_MOVING | wire.ST_FAULT) and st.fault == 0


def test_a_streamed_motion_runs_on_the_points_set_since_the_last_moves_only(seg):
    """A vector reused without a DIMP holds the last motion's points: a streamed MOVES takes only
    those set since its last MOVES (whatever the order they came in: a MOVES resent after a
    checksum refusal comes behind points sent after it), and wants its first three."""
    bench = Bench()
    pts, ms = _points(bench, seg), math.ceil(seg.duration_s * 1000)
    assert bench.cmd(f"DIMP A {N}") == [wire.Done()]
    for i, c in enumerate(pts):
        assert _setpv(bench, i, c) == [wire.Done()]
    assert bench.cmd(f"MOVES A 1 {N} {ms}") == [wire.Done()]  # every point used: none fresh now
    bench.run(seg.duration_s + 0.6, poll_every_s=0.1)
    back = pts[::-1]
    for i in (0, 1, 3):  # the third missing: the first interval is not defined
        assert _setpv(bench, i, back[i]) == [wire.Done()]
    (err,) = bench.cmd(_strip(wire.moves("A", 1, N, ms, stream=True)))
    assert isinstance(err, wire.ErrorLine)
    assert err.text == "POINT A[3] NOT SET SINCE THE LAST MOVES (a streamed motion needs its first 3)"
    assert _setpv(bench, 2, back[2]) == [wire.Done()] and _setpv(bench, 5, back[5]) == [wire.Done()]
    assert bench.cmd(_strip(wire.moves("A", 1, N, ms, stream=True))) == [wire.Done()]
    spline = bench.ctl.queue.motions[-1].spline
    assert spline.held == 4 and not np.isnan(spline.points_rad[5, 0]) and np.isnan(spline.points_rad[6:, 0]).all()
    (err,) = bench.cmd(f"MOVES A 1 {N} 900 STREAMS")
    assert isinstance(err, wire.ErrorLine) and err.text == "SYNTAX: MOVES name first last duration_ms [STREAM] [ID kk]"


def test_a_streamed_motion_dropped_before_it_started_takes_no_more_points(seg):
    """Queued behind a motion and cleared (CLRBUF) before it began: its vector is a plain vector
    again, whose points a later upload sets."""
    bench = Bench()
    pts = _points(bench, seg)
    ms = math.ceil(seg.duration_s * 1000)
    assert bench.cmd(f"DIMP B {N}") == [wire.Done()]
    for i, c in enumerate(pts):
        assert bench.cmd(_strip(wire.setpv("B", i + 1, c))) == [wire.Done()]
    assert bench.cmd(f"MOVES B 1 {N} {ms}") == [wire.Done()]  # runs now
    back = pts[::-1]
    assert bench.cmd(f"DIMP A {N}") == [wire.Done()]
    for i in range(4):
        assert _setpv(bench, i, back[i]) == [wire.Done()]
    assert bench.cmd(_strip(wire.moves("A", 1, N, ms, stream=True))) == [wire.Done()]  # queued behind
    bench.run(0.1)
    assert bench.cmd("CLRBUF") == [wire.Done()]
    assert _setpv(bench, 2, back[2]) == [wire.Done()]  # not a point in use: the motion is gone
    bench.run(seg.duration_s + 0.5, poll_every_s=0.1)
    st = bench.poll()
    assert st.motion == 0 and st.fault == 0 and not st.status & wire.ST_MOVING  # B ran; nothing after it


def test_a_streamed_moves_checks_the_velocity_of_the_points_it_holds(seg):
    """The check sampled the spline to the end of what the held points define, where the next
    segment begins and its velocity took 0 x the tangent of a point not there (NaN): every
    streamed MOVES passed its velocity check unseen (`TOO FAST: ... needs nan deg/s` showed it
    when the acceleration failed). Three held points 10 ms apart over 40 deg: refused by name."""
    bench = Bench()
    pts = _points(bench, seg)
    assert bench.cmd(f"DIMP A {N}") == [wire.Done()]
    far = pts[0] + np.array([0, 0, math.radians(20) / bench.profile.rad_per_count[2], 0, 0])
    for i, counts in enumerate((pts[0], np.rint((pts[0] + far) / 2), np.rint(far))):
        assert _setpv(bench, i, counts) == [wire.Done()]
    (err,) = bench.cmd(_strip(wire.moves("A", 1, N, 150, stream=True)))
    assert isinstance(err, wire.ErrorLine) and err.text.startswith("TOO FAST: axis 3 needs "), err
    needs = float(err.text.split("needs ")[1].split(" deg/s")[0])
    assert math.isfinite(needs) and needs > 150.0, err.text


def test_points_left_by_a_motion_that_never_ran_are_taken_by_the_next_streamed_one_until_a_dimp(seg):
    """A vector filled for a motion whose MOVES never went (the host dropped it: a fault, a staged
    motion given up): its points are set since the vector's last MOVES, so a streamed MOVES there
    runs from them (the new motion's first points, then the old one's: refused TOO FAST in the
    noisy cycles). DIMP clears them: the host defines such a vector again (VectorBanks.usable)."""
    bench = Bench()
    stale = _points(bench, seg)[::-1]  # the dropped motion's: the way back
    ms = math.ceil(seg.duration_s * 1000)
    assert bench.cmd(f"DIMP A {N}") == [wire.Done()]
    for i, c in enumerate(stale):
        assert _setpv(bench, i, c) == [wire.Done()]
    pts = _points(bench, seg)
    for i in range(3):  # the new motion's first three, then its MOVES ... STREAM
        assert _setpv(bench, i, pts[i]) == [wire.Done()]
    (err,) = bench.cmd(_strip(wire.moves("A", 1, N, ms, stream=True)))
    assert isinstance(err, wire.ErrorLine) and err.text.startswith("TOO FAST"), err
    pts, _ = _start(bench, seg, held=3)  # DIMP first: only its own points are there
    spline = bench.ctl.queue.motions[-1].spline
    assert spline.held == 3 and np.isnan(spline.points_rad[3:, 0]).all()
