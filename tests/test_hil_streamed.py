"""The streamed start over a real pseudo-terminal at 9600 baud: the program-mode driver
(hal/mk2/program.py) against the simulated controller (python -m firmware_sim --pty)."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

from daemon.core.timing import time_path
from hal.mk2.program import Mk2ProgramHardware
from mk2spec.robot import default_profile
from mk2spec.spline import needed_at_s, stream_prefix
from tests.test_hil_serial import REPLY_TIMEOUT_S, Firmware

pytestmark = pytest.mark.hil

MOVE_DEG = [100, 20, -30, 60, 90]  # from home: 1.9 s, 49 points 40 ms apart


class _LinesSeen(Mk2ProgramHardware):
    """The driver as it is, keeping every line it writes to the pty (and where a run was asked for)."""

    def __init__(self, *args, **kw):
        self.lines: list[str] = []
        super().__init__(*args, **kw)

    def _send(self, data: bytes) -> None:
        self.lines.append(data.decode("ascii").rstrip("\r"))
        super()._send(data)

    def _on_run_trajectory(self, *args, **kw) -> None:
        self.lines.append("# run")
        super()._on_run_trajectory(*args, **kw)


def _run(fw, believed_baud=None, stop_after_s=None, move_deg=MOVE_DEG, hardware=Mk2ProgramHardware):
    """One long straight motion from home; the driver's events and its last state.
    `believed_baud`: what the driver takes its line for once it has measured it; `stop_after_s`:
    a stop asked for this long after the motion."""
    profile = default_profile()
    hw = hardware(profile, url=fw.device, baud=9600, reply_timeout_s=REPLY_TIMEOUT_S, max_point_interval_s=0.04)
    events = []
    hw.on_event = lambda event, **fields: events.append((event, fields))
    try:
        hw.configure()
        hw.activate()
        hw.expect_arrival_tolerance(math.radians(0.05))  # as the daemon's loop does, at its start
        deadline = time.monotonic() + 5.0  # idle: the driver measures its line (with the real baud)
        while "line_factor" not in hw.stats():
            assert time.monotonic() < deadline, hw.stats()
            time.sleep(0.02)
        if believed_baud is not None:
            hw.baud = believed_baud
        home = np.degrees(profile.home_rad)
        traj = time_path(
            np.radians([home, home + move_deg]), profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2
        )
        hw.trajectory_queue.run(traj, math.radians(0.05))
        if stop_after_s is not None:
            time.sleep(stop_after_s)
            hw.trajectory_queue.stop()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            st = hw.read(0)
            if st.faults or (st.program and st.program.finished):
                break
            time.sleep(0.02)
        time.sleep(1.0)  # at rest, whatever happened
        stats = hw.stats()
        if isinstance(hw, _LinesSeen):
            stats["lines"] = list(hw.lines)
        return traj, events, st, hw.read(0), stats
    finally:
        hw.shutdown()


def test_a_long_motion_starts_before_its_points_are_all_up():
    fw = Firmware()
    try:
        traj, events, st, rest, stats = _run(fw)
    finally:
        fw.stop()
    assert not st.faults and st.program.finished and stats["streamed_starts"] == 1
    assert 0.9 < stats["line_factor"] < 2.0  # measured while idle, and by the motion's own upload
    (up,) = [f for e, f in events if e == "link_uploaded"]
    assert up["points"] == 49 and up["streamed"] == 1
    assert up["waited_s"] < 0.75 * up["points_s"]  # it moved while a quarter of its points went up, at least
    measured_s = (st.program.arrived_ns - st.program.started_ns) * 1e-9
    assert abs(measured_s / traj.motion_time_s - 1) < 0.03
    goal = np.degrees(default_profile().home_rad) + MOVE_DEG
    assert np.allclose(np.degrees(rest.position_rad), goal, atol=0.01)


def test_the_first_motion_after_idle_sends_only_its_points_and_its_moves():
    """Idle, the driver cleared the queue with the band the daemon said to expect, defined the first
    vectors of the next banks and set their point 1 to where the arm rests: the first motion's
    upload has no DIMP, no ARRIVAL and no point 1 (each a round trip of the line, or a line's worth
    of bytes, before its first point). The controller ran it from that point 1, on time, and
    stamped its arrival in that band."""
    fw = Firmware()
    try:
        traj, events, st, rest, stats = _run(fw, move_deg=[60, 10, -20, 40, 60], hardware=_LinesSeen)
        lines = stats["lines"]
    finally:
        fw.stop()
    (up,) = [f for e, f in events if e == "link_uploaded"]
    assert up["points"] <= 48 and up["defined"] == 0 and up["streamed"] == 1, up
    lines = [re.sub(r"\A#[0-9A-F]{2} ", "", line.split("*")[0]) for line in lines]  # without numbers, checksums
    run = lines.index("# run")
    last = max(i for i, line in enumerate(lines) if line.startswith(("SETPV A1[", "MOVES A1 ")))
    idle, upload = lines[:run], lines[run + 1 : last + 1]  # before the run; its upload
    home_counts = " ".join(str(int(c)) for c in np.rint(default_profile().home_rad / default_profile().rad_per_count))
    assert f"SETPV A1[1] {home_counts}" in idle and any(line.startswith("ARRIVAL ") for line in idle), idle
    first = [line for line in upload if line.startswith(("SETPV A1[", "MOVES A1 ", "DIMP", "ARRIVAL", "CLRBUF"))]
    assert first[0] == "SETPV A1[2]" or first[0].startswith("SETPV A1[2] "), first[:3]
    assert not any(line.startswith(("SETPV A1[1] ", "DIMP", "ARRIVAL", "CLRBUF")) for line in first), first
    assert sum(line.startswith("SETPV A1[") for line in first) == up["points"] - 1
    assert st.program.finished and st.program.arrived_ns is not None
    measured_s = (st.program.arrived_ns - st.program.started_ns) * 1e-9
    assert abs(measured_s / traj.motion_time_s - 1) < 0.03
    goal = np.degrees(default_profile().home_rad) + [60, 10, -20, 40, 60]
    assert np.allclose(np.degrees(rest.position_rad), goal, atol=0.01)


def test_a_streamed_moves_resent_behind_its_points_still_runs_on_them():
    """The MOVES ... STREAM line corrupted on the way up: refused for its checksum, it goes again
    behind the points that were in flight after it, and the controller takes those too (set since
    the vector's last MOVES): the motion runs to its goal, no fault."""
    fw = Firmware("--corrupt-line", "STREAM")
    try:
        traj, events, st, rest, stats = _run(fw)
    finally:
        fw.stop()
    assert not st.faults and st.program.finished and stats["checksum_retries"] == 1
    assert stats["streamed_starts"] == 1
    measured_s = (st.program.arrived_ns - st.program.started_ns) * 1e-9
    assert abs(measured_s / traj.motion_time_s - 1) < 0.03
    goal = np.degrees(default_profile().home_rad) + MOVE_DEG
    assert np.allclose(np.degrees(rest.position_rad), goal, atol=0.01)


def test_a_line_slower_than_the_driver_planned_for_stops_the_arm_with_late_point():
    """The driver plans the start with a line three times as fast as it is: the controller stops the arm
    at the first point it lacks and latches LATE POINT, and the driver reads that fault. (Here the
    points fall behind in the motion's braking, which is at the bound: the stop, at the bound too,
    ends about where the motion would have; on the straight line, with no arrival stamp.)"""
    fw = Firmware()
    try:
        traj, events, st, rest, _ = _run(fw, believed_baud=3 * 9600)
    finally:
        fw.stop()
    assert "LATE POINT" in st.faults and "LATE POINT" in rest.faults and not rest.moving
    assert st.program.started_ns is not None and st.program.arrived_ns is None
    moved_deg = np.degrees(rest.position_rad - default_profile().home_rad)
    s = moved_deg[0] / MOVE_DEG[0]
    assert 0.1 < s and np.max(np.abs(moved_deg - s * np.array(MOVE_DEG))) < 0.1


@pytest.mark.parametrize("stop_after_s", [0.1, 0.3])
def test_a_stop_while_a_streamed_start_goes_up_keeps_the_arm_at_rest(stop_after_s):
    """A stop while the points the MOVES waits for go up (0.1 s) or as it goes out (0.3 s): the
    MOVES among the points is not sent after the stop's A, or the A stops it; the arm stays
    within a few degrees of where it was."""
    fw = Firmware()
    try:
        traj, events, st, rest, _ = _run(fw, stop_after_s=stop_after_s)
    finally:
        fw.stop()
    assert not rest.moving and not rest.faults
    moved_deg = np.degrees(rest.position_rad - default_profile().home_rad)
    assert np.max(np.abs(moved_deg)) < 5.0, moved_deg


@pytest.mark.parametrize("line_s, motion_s", [(0.045, 0.03), (0.03, 0.045)])
def test_the_streamed_prefix_makes_every_later_point_in_time(line_s, motion_s):
    """stream_prefix against a walk through the schedule it promises: a line slower than the
    motion needs its points (the last point binds) and a faster one (the first ones bind)."""
    n, lead, reply = 40, 0.257, 0.083
    k = stream_prefix([10] * n, motion_s, line_s / 10, lead, reply)
    assert 3 <= k < n
    arrival = reply + np.arange(1, n - k + 1) * line_s  # after the motion's start
    need = np.array([needed_at_s(q, motion_s) for q in range(k, n)])
    assert np.all(arrival + lead <= need + 1e-9)
    earlier = reply + np.arange(1, n - k + 2) * line_s  # one point fewer held: one is late
    assert np.any(earlier + lead > np.array([needed_at_s(q, motion_s) for q in range(k - 1, n)]) + 1e-9)
    # Queued behind motions that end 1 s from now: as many points as go up by then are held.
    assert stream_prefix([10] * n, motion_s, line_s / 10, lead, reply, earliest_s=1.0) == max(k, int(1.0 / line_s))
