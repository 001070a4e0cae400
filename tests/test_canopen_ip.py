"""The CANopen backend in interpolated position mode (CiA 402, 0x6060 = 7) against the simulated
drives on python-can's virtual bus, in real time at 250 Hz: the set-up chooses it from 0x6502,
the drives hold the window's future in their buffer, a host stall within it changes nothing the
arm does, and running dry is the UNDERRUN stop on the path."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from hal import HardwareError, JointCommand
from mk2spec import canopen as co
from mk2spec.row_buffer import rows_to_brake
from tests.test_canopen import RATE_HZ, Bench, _sdo

pytestmark = pytest.mark.realtime

PERIOD_NS = int(round(1e9 / RATE_HZ))
DELTA = np.radians([24.0, -12.0, 0.0, 0.0, 0.0])  # a straight joint-space line
ACCEL = 3.0  # rad/s^2 along the line's parameter (within every joint's bound)


def _line(t: float):
    """A rest-to-rest bang-bang along DELTA (eqs. 11-12's shape): position, velocity, acceleration."""
    length = float(np.linalg.norm(DELTA))
    tb = math.sqrt(length / ACCEL)
    t = min(max(t, 0.0), 2 * tb)
    if t < tb:
        s, sd, sdd = 0.5 * ACCEL * t * t, ACCEL * t, ACCEL
    else:
        u = 2 * tb - t
        s, sd, sdd = length - 0.5 * ACCEL * u * u, ACCEL * u, -ACCEL if u > 0 else 0.0
    unit = DELTA / length
    return s * unit, sd * unit, sdd * unit


class IpBench(Bench):
    """Ticks that hand the drives a window: the setpoint and the rows of the next `ahead_s`."""

    def __init__(self, profile, **kw):
        kw.setdefault("hal", {})
        kw["hal"] = {"mode": "auto", **kw["hal"]}
        super().__init__(profile, **kw)
        self.duration_s = 2 * math.sqrt(float(np.linalg.norm(DELTA)) / ACCEL)
        self.fills: list[float] = []
        self.machine_stall_s = 0.0  # the longest the loop stood still that run() did not ask for

    def ahead_s(self, span_s: float) -> float:
        """The span and the stop along the rows beyond it, as pickd's setpoint table sizes its
        look-ahead (daemon/rt/table.py): the drive brakes along the rows, not at its bounds."""
        rows = np.array([self.row(k, 0) for k in range(int(self.duration_s * RATE_HZ) + 2)])
        return span_s + rows_to_brake(rows, 1.0 / RATE_HZ, self.profile.acceleration_max_rad_s2)

    def row(self, k: int, start: int) -> np.ndarray:
        q, v, a = _line((k - start) / RATE_HZ)
        return np.concatenate((self.q0 + q, v, a))

    def run(self, span_s=0.2, start_after=25, stall_at_s=None, stall_s=0.0, then_s=0.4):
        """Tick the line (starting `start_after` ticks in) with the window of a `span_s` span, the
        rows sampled once (a setpoint table) and the deadlines a late tick overran skipped, as
        pickd's loop does; sleep `stall_s` once at `stall_at_s` into the motion (the loop stood
        still: no write, no read, no SYNC). Each tick's (tick, state or error)."""
        ahead = math.ceil(self.ahead_s(span_s) * RATE_HZ)
        end = start_after + int((self.duration_s + then_s) * RATE_HZ)
        table = np.array([self.row(j, start_after) for j in range(end + ahead + 1)])
        d = self.profile.dof
        self.t0_ns, out, k, stalled = time.monotonic_ns(), [], 0, False
        self.machine_stall_s, woke_ns = 0.0, self.t0_ns
        while k < end:
            k = max(k + 1, (time.monotonic_ns() - self.t0_ns) // PERIOD_NS)  # skip what was overrun
            deadline = self.t0_ns + k * PERIOD_NS
            while time.monotonic_ns() < deadline:
                time.sleep(0.0003)
            now_ns = time.monotonic_ns()
            self.machine_stall_s = max(self.machine_stall_s, (now_ns - woke_ns) * 1e-9 - 1.0 / RATE_HZ)
            woke_ns = now_ns
            if stall_at_s is not None and not stalled and (k - start_after) / RATE_HZ >= stall_at_s:
                stalled = True
                time.sleep(stall_s)
                woke_ns = time.monotonic_ns()  # the stall asked for is not the machine's
                self.stall_taken_s = (woke_ns - now_ns) * 1e-9  # what the machine made of it
                continue
            head = table[k]
            try:
                self.hw.write(
                    JointCommand(
                        head[:d], head[d : 2 * d], head[2 * d :], deadline, table[k + 1 : k + 1 + ahead], PERIOD_NS
                    )
                )
                out.append((k, self.hw.read(deadline)))
                self.fills.append(self.hw.stats()["buffer_fill_s"])
            except HardwareError as exc:
                out.append((k, exc))
                break
        return out


@pytest.fixture
def ip_bench(profile):
    b = IpBench(profile).start()
    yield b
    b.close()


def test_set_up_chooses_interpolated_position_from_0x6502_and_configures_the_buffer(ip_bench):
    events = []
    ip_bench.hw.on_event = lambda name, level, **fields: events.append((name, fields))
    for ax in ip_bench.arm.axes:
        assert ax.mode == co.MODE_IP and ax.state == "OPERATION ENABLED"
        assert _sdo(ax, co.SUPPORTED_DRIVE_MODES) == co.SUPPORTS_IP | co.SUPPORTS_CSP
        assert _sdo(ax, co.IP_SUBMODE) == co.IP_SUBMODE_CATMULL_ROM
        assert (_sdo(ax, co.IP_TIME_PERIOD, 1), _sdo(ax, co.IP_TIME_PERIOD, 2)) == (16, -3)  # 4 SYNC periods
        assert _sdo(ax, co.IP_DATA_CONFIG, co.IP_CONFIG_ORGANISATION) == co.IP_ORGANISATION_RING
        assert _sdo(ax, co.IP_DATA_CONFIG, co.IP_CONFIG_CLEAR) == 1
        # RPDO1: controlword, the record, its SYNC counter, on the host's event; TPDO1 adds the fill
        assert [_sdo(ax, 0x1600, s) for s in range(4)] == [3, 0x60400010, 0x60C10120, 0x20040008]
        assert _sdo(ax, 0x1400, 2) == 255
        assert [_sdo(ax, 0x1A00, s) for s in range(5)] == [4, 0x60410010, 0x60640020, 0x20020008, 0x20030008]
    assert ip_bench.hw.ip_mode and ip_bench.hw.setpoint_sink.span_s == pytest.approx((200 - 12) / RATE_HZ)
    assert ip_bench.hw.stats()["drive_mode"] == "ip"
    assert ("link_canopen_mode", {"count": 0, "mode": "ip", "reason": "every axis offers it"}) in events


def test_drives_without_interpolated_position_fall_back_to_csp_or_are_refused_when_it_is_asked(profile):
    b = Bench(profile, sim={"ip_supported": False}, hal={"mode": "auto"}).start()
    try:
        assert not b.hw.ip_mode and all(ax.mode == co.MODE_CSP for ax in b.arm.axes)
        assert b.hw.stats()["drive_mode"] == "csp"
    finally:
        b.close()
    b = Bench(profile, sim={"ip_supported": False}, hal={"mode": "ip"})
    try:
        refused = r"node 1 \(joint 1\) offers no interpolated position mode \(0x6502 = 0x00000080\)"
        with pytest.raises(HardwareError, match=refused):
            b.start()
    finally:
        b.close()


def _goal_counts(bench):
    return np.rint((bench.q0 + DELTA) / bench.profile.rad_per_count)


def _following(out, after_k=0):
    """The worst |position - reference| (deg) of the states from tick `after_k` on."""
    errs = [
        math.degrees(np.max(np.abs(st.position_rad - st.reference_rad)))
        for k, st in out
        if k >= after_k and not isinstance(st, Exception) and st.reference_rad is not None
    ]
    return max(errs)


def _assert_an_underrun_stop_on_the_line(bench, out) -> None:
    """The end a stall past the span must have: EMCY 0xFF10, the arm at rest short of the goal on
    the line it was following."""
    err = out[-1][1]
    assert isinstance(err, HardwareError), out[-1]
    assert "EMCY from node 1 (joint 1): 0xFF10 UNDERRUN" in str(err)
    bench.hw.on_error(str(err))
    bench.wait_at_rest()
    moved = bench.arm.model.theta - bench.q0
    assert 0 < moved[0] < DELTA[0]  # stopped short of the goal
    assert moved[1] / moved[0] == pytest.approx(DELTA[1] / DELTA[0], abs=0.01)  # on the line


def test_a_motion_follows_the_drives_buffer_and_settles_to_a_count(ip_bench):
    out = ip_bench.run()
    if ip_bench.machine_stall_s > 0.2:
        # This machine stood the whole process (the host and the in-process drives) still past the
        # shipped span: 0.236 s once in ~20 fresh-clone runs (b999b67). The end the design gives
        # that is the stall test's below; it is the one asserted, not a motion no stall touched.
        _assert_an_underrun_stop_on_the_line(ip_bench, out)
        return
    assert not any(isinstance(st, Exception) for _, st in out), out[-1]
    assert np.max(np.abs(out[-1][1].counts - _goal_counts(ip_bench))) <= 1
    assert _following(out) < 0.2
    # mid-motion: the first state at or after that tick (a late tick skips the ones it overran,
    # so that very tick may have none: StopIteration in one run here)
    i = next(i for i, (k, _) in enumerate(out) if k >= 25 + int(0.5 * ip_bench.duration_s * RATE_HZ))
    assert out[i][1].moving and ip_bench.hw.stats()["records"] > 0
    # mid-motion the drives hold the window's future (the TPDOs' 0x2003), less a record or two
    ahead_s = ip_bench.ahead_s(0.2)
    assert ahead_s - 2 * 4 / RATE_HZ <= ip_bench.fills[i] <= ahead_s


def test_a_host_stall_within_the_span_leaves_the_motion_as_planned(ip_bench):
    """The loop stands still 150 ms mid-motion: no SYNC, no record, no read. The drives run on
    their buffer; after the stall the arm is where the plan says, and it arrives on time."""
    out = ip_bench.run(span_s=0.2, stall_at_s=0.25, stall_s=0.15)
    took = (ip_bench.stall_taken_s, ip_bench.machine_stall_s)
    assert not any(isinstance(st, Exception) for _, st in out), (out[-1], "stall taken, machine's", took)
    assert ip_bench.hw.stats()["host_stalls"] >= 1
    resumed = next(k for k, _ in out if k > 25 + int(0.3 * RATE_HZ))
    assert _following(out, after_k=resumed) < 0.2
    arrived = next(k for k, st in out if k > 25 and np.max(np.abs(st.counts - _goal_counts(ip_bench))) <= 3)
    assert abs((arrived - 25) / RATE_HZ - ip_bench.duration_s) < 0.06
    assert ip_bench.arm.model.faults == []


def test_a_stall_past_the_span_is_an_underrun_stop_on_the_path_and_a_reset_moves_again(ip_bench):
    out = ip_bench.run(span_s=0.2, stall_at_s=0.2, stall_s=0.8)
    _assert_an_underrun_stop_on_the_line(ip_bench, out)
    assert ip_bench.hw.recover()
    assert all(ax.state == "OPERATION ENABLED" for ax in ip_bench.arm.axes)
    ip_bench.q0 = ip_bench.hw.read(time.monotonic_ns()).position_rad.copy()
    again = ip_bench.run(then_s=0.3)
    assert not any(isinstance(st, Exception) for _, st in again), again[-1]
    assert np.max(np.abs(again[-1][1].counts - _goal_counts(ip_bench))) <= 1
