"""The buffered stream's halt, in-process (firmware_sim's controller, bytes and time in, frames
out): the H frame of a tick brakes the arm along the rows the controller holds, from that tick's
row, within the bounds, to rest; the W frames carry ST_HALT until then and no fault after; records
that come meanwhile are dropped; the controller then holds where it stopped and takes records
again (docs/mk2-protocol.md, "Buffered stream")."""

from __future__ import annotations

import numpy as np

from mk2spec import buffered_stream as bs
from mk2spec import protocol as wire
from tests.test_mk2_controller import Bench

RATE_HZ, TICK_S = 200, 0.005
ACCEL_RAD_S2, CRUISE_RAD_S = 4.0, 1.2  # joint 1: from rest to a cruise (within its 5.06 rad/s^2)


def _joint1_rad(t_s: float) -> float:
    ramp_s = CRUISE_RAD_S / ACCEL_RAD_S2
    if t_s <= 0:
        return 0.0
    if t_s < ramp_s:
        return 0.5 * ACCEL_RAD_S2 * t_s * t_s
    return 0.5 * ACCEL_RAD_S2 * ramp_s * ramp_s + CRUISE_RAD_S * (t_s - ramp_s)


def _record(b: Bench, tick: int, joint1_rad: float) -> bytes:
    q = b.profile.home_rad.copy()
    q[0] += joint1_rad
    return bs.RecordFrame(tick, tuple(int(c) for c in np.rint(q / b.profile.rad_per_count))).encode()


def _tick(b: Bench, tick: int, before: bytes = b"") -> bs.BufferedState:
    """The host's tick `tick` (after `before`) at its time; the controller's W frame of it."""
    b.run(tick * TICK_S - b.t)
    b.ctl.receive(before + bs.TickFrame(tick).encode(), b.t)
    frames = [bs.parse_buffered_state(x) for x in b.splitter.feed(b.ctl.take_output(b.t))]
    (state,) = [f for f in frames if isinstance(f, bs.BufferedState)]
    return state


def test_a_halt_brakes_along_the_rows_held_to_rest_without_a_fault_and_the_controller_holds_there():
    b = Bench()
    assert b.cmd(f"STREAM {RATE_HZ} BUFFER 4") == [wire.Done()]
    rpc = b.profile.rad_per_count
    home = b.profile.home_rad
    # The motion's records 0.9 s ahead (the controller reads them up to 216 ticks on), then ticks.
    b.ctl.receive(b"".join(_record(b, k, _joint1_rad(k * TICK_S)) for k in range(0, 184, 4)), b.t)
    states = {k: _tick(b, k) for k in range(0, 100)}
    assert not any(s.status & (wire.ST_FAULT | wire.ST_HALT) for s in states.values())
    at_halt = np.array(states[99].counts) * rpc
    assert abs(states[99].counts[0] * rpc[0] - home[0] - _joint1_rad(99 * TICK_S)) < 0.01  # as planned
    states[100] = _tick(b, 100, bs.HaltFrame(100).encode())
    assert states[100].status & wire.ST_HALT
    late = _record(b, 184, _joint1_rad(184 * TICK_S))  # a record while the brake runs: dropped
    for k in range(101, 260):
        states[k] = _tick(b, k, late if k == 110 else b"")
    halting = [k for k, s in states.items() if s.status & wire.ST_HALT]
    assert halting == list(range(100, halting[-1] + 1))  # from the H frame's tick until at rest
    brake_s = CRUISE_RAD_S / b.profile.acceleration_max_rad_s2[0]  # joint 1 alone: its bound
    assert abs((halting[-1] - 100) * TICK_S - brake_s) <= 2 * TICK_S
    end = states[259]
    assert not end.status & (wire.ST_FAULT | wire.ST_PROTECTIVE_STOP | wire.ST_MOVING) and end.fault == 0
    q_end = np.array(end.counts) * rpc
    assert np.allclose(q_end[1:], home[1:], atol=2 * rpc[1:])  # on the line: joint 1 alone moved
    # where a brake at the bound from the halt's row ends (0.5 v^2 / a beyond it), within 0.05 deg
    stop_rad = _joint1_rad(100 * TICK_S) + 0.5 * CRUISE_RAD_S * brake_s
    assert abs(q_end[0] - home[0] - stop_rad) < np.radians(0.05), (q_end[0] - home[0], stop_rad)
    assert q_end[0] - home[0] < _joint1_rad(183 * TICK_S)  # short of the last record held
    assert at_halt[0] < q_end[0]
    assert b.ctl.ring.counters["records_in_halt"] == 1 and b.ctl.model.buffer.halts == 1
    # Held there; records again: a hold at the arm as measured (a count or two off its rest), then
    # a motion back, both followed without a fault.
    held = end.counts
    b.ctl.receive(b"".join(bs.RecordFrame(k, held).encode() for k in (264, 268, 272)), b.t)
    for k in range(260, 300):
        end = _tick(b, k)
    assert end.fault == 0 and not end.status & wire.ST_MOVING
    assert np.abs(np.subtract(end.counts, held)).max() <= 2
