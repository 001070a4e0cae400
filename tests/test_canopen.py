"""The CANopen backend against the simulated drives on python-can's virtual bus (in-process, real
canopen nodes on both sides, real time at 250 Hz), in cyclic synchronous position mode: the mode
pickd falls back to on drives without interpolated position mode (0x6502), and where it is asked
for (`mode = "csp"`). Interpolated position mode: tests/test_canopen_ip.py."""

from __future__ import annotations

import math
import os
import re
import struct
import time
import uuid

import can
import numpy as np
import pytest

from firmware_sim.canopen.drives import SimulatedCanopenArm
from firmware_sim.canopen.faults import CanFault
from firmware_sim.canopen.slcan import HOST_BACKLOG_FRAMES, SlcanBridge, decode_frame, encode_frame
from firmware_sim.serve import open_raw_pty
from hal import GripperState, HardwareError, JointCommand, open_hardware
from hal.canopen.settings import CanopenSettings
from mk2spec import canopen as co
from mk2spec.model import SimParams

# The drives run in threads on the real clock, the ticks on deadlines: a timing property.
pytestmark = pytest.mark.realtime

RATE_HZ = 250.0


class Bench:
    """The simulated arm and the master on one virtual channel; ticks paced by the wall clock."""

    def __init__(self, profile, sim: dict | None = None, hal: dict | None = None, params=SimParams()):
        self.profile = profile
        channel = f"test-{uuid.uuid4().hex[:8]}"
        self.arm = SimulatedCanopenArm(profile, can.Bus(interface="virtual", channel=channel), params, **(sim or {}))
        self.hw = open_hardware(
            "canopen",
            profile,
            {"interface": "virtual", "channel": channel, "rate_hz": RATE_HZ, "mode": "csp", **(hal or {})},
        )
        self.t0_ns = time.monotonic_ns()
        self.k = 0

    def start(self):
        self.hw.configure()
        self.hw.activate()
        self.q0 = self.hw.read(time.monotonic_ns()).position_rad.copy()
        return self

    def tick(self, q) -> object:
        """One tick at its deadline: write then read (the loop's order); the state, or the error."""
        self.k += 1
        deadline = self.t0_ns + int(self.k * 1e9 / RATE_HZ)
        while time.monotonic_ns() < deadline:
            time.sleep(0.0003)
        now = deadline  # the loop stamps a tick with its deadline
        try:
            self.hw.write(JointCommand(np.asarray(q, float), np.zeros(5), np.zeros(5), now))
            return self.hw.read(now)
        except HardwareError as exc:
            return exc

    def move(self, delta_rad, seconds: float, then_s: float = 0.3):
        """A smoothstep from q0 by delta over `seconds`, then hold; every tick's result."""
        self.t0_ns, self.k = time.monotonic_ns(), 0
        out = []
        n = int((seconds + then_s) * RATE_HZ)
        for i in range(n):
            s = min(i / (seconds * RATE_HZ), 1.0)
            out.append(self.tick(self.q0 + np.asarray(delta_rad) * s * s * (3 - 2 * s)))
            if isinstance(out[-1], Exception):
                break
        return out

    def wait_at_rest(self, timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.arm.moving():
            assert time.monotonic() < deadline, "the simulated arm did not come to rest"
            time.sleep(0.01)

    def close(self):
        self.hw.shutdown()
        self.arm.close()


@pytest.fixture
def bench(profile):
    b = Bench(profile).start()
    yield b
    b.close()


def _sdo(drive, index, sub=0):
    """The simulated node's own object dictionary, through its SDO server's local access."""
    obj = drive.node.sdo[index]
    return obj.raw if hasattr(obj, "raw") else obj[sub].raw


def test_set_up_configures_every_node_by_sdo_and_enables_it(bench, profile):
    arm = bench.arm
    for j, ax in enumerate(arm.axes):
        assert ax.state == "OPERATION ENABLED" and ax.mode == co.MODE_CSP
        assert _sdo(ax, co.CYCLE_PERIOD_US) == 4000 and _sdo(ax, co.SYNC_COUNTER_OVERFLOW) == 240
        assert _sdo(ax, co.SYNC_WATCHDOG_PERIODS) == 12 and _sdo(ax, co.HEARTBEAT_PRODUCER_MS) == 50
        lo, hi = _sdo(ax, co.SOFTWARE_POSITION_LIMIT, 1), _sdo(ax, co.SOFTWARE_POSITION_LIMIT, 2)
        rpc = profile.rad_per_count[j]
        assert lo * rpc >= profile.position_min_rad[j] - 1e-12 and (lo - 1) * rpc < profile.position_min_rad[j]
        assert hi * rpc <= profile.position_max_rad[j] + 1e-12 and (hi + 1) * rpc > profile.position_max_rad[j]
        # the PDO mapping the master wrote: RPDO1 controlword + target, TPDO1 statusword + position
        assert [_sdo(ax, 0x1600, s) for s in (0, 1, 2)] == [2, 0x60400010, 0x607A0020]
        assert [_sdo(ax, 0x1A00, s) for s in (0, 1, 2, 3)] == [3, 0x60410010, 0x60640020, 0x20020008]
        assert _sdo(ax, 0x1800, 2) == 1 and _sdo(ax, 0x1400, 2) == 1  # synchronous
    assert arm.gripper.state == "OPERATION ENABLED" and arm.gripper.mode == co.MODE_PROFILE_POSITION
    st = bench.tick(bench.q0)
    assert st.faults == () and st.in_position and not st.moving
    assert np.allclose(st.position_rad, profile.home_rad, atol=profile.rad_per_count.max())


def test_the_drives_hold_a_target_beyond_the_software_limits_the_master_wrote(bench, profile):
    """The master's LimitGuard refuses such a setpoint; the drive is the second line (0x607D)."""
    ax = bench.arm.axes[0]
    hi = _sdo(ax, co.SOFTWARE_POSITION_LIMIT, 2)
    ax.on_target(hi + 1000)
    assert ax.target_counts == hi and ax.statusword() & co.SW_INTERNAL_LIMIT
    ax.on_target(hi - 5)
    assert ax.target_counts == hi - 5 and not ax.statusword() & co.SW_INTERNAL_LIMIT


def test_a_motion_over_the_bus_follows_its_targets_and_settles_to_a_count(bench, profile):
    delta = np.radians([20.0, -10.0, 0.0, 5.0, 0.0])
    out = bench.move(delta, 1.0)
    assert not any(isinstance(s, Exception) for s in out), out[-1]
    final = out[-1]
    goal_counts = np.rint((bench.q0 + delta) / profile.rad_per_count)
    assert np.max(np.abs(final.counts - goal_counts)) <= 1
    # Mid-move the measurement trails its reference (the target of the SYNC before the one it
    # answers) by far less than it trails the newest target.
    mid = out[int(0.5 * RATE_HZ)]
    assert mid.reference_rad is not None and mid.moving
    lag_ref = np.abs(mid.reference_rad - mid.position_rad)[0]
    assert math.degrees(lag_ref) < 0.1
    assert bench.arm.counters["sync_gaps"] == 0 and bench.hw.stats()["syncs"] >= len(out)


def test_a_late_tick_and_the_ticks_it_skipped_are_no_following_error(bench, profile):
    """One tick 14 ms late mid-motion, the next three deadlines skipped (the loop's way after an
    overrun; CI's loaded runs): its SYNC leaves late and the counter jumps. The drives apply it on
    their schedule and sample at the SYNC's slot; the master extrapolates the target before a gap
    as the drives do. Before: about (lateness + skipped periods) x speed against the reference (in
    pickd at 144 deg/s: 2.2-2.4 deg, a following error fault; here 60 deg/s)."""
    delta = np.radians([40.0, 0.0, 0.0, 0.0, 0.0])  # peak 60 deg/s, 240 deg/s^2: within the profile
    seconds, n_late = 1.0, int(0.5 * RATE_HZ)
    bench.t0_ns, bench.k = time.monotonic_ns(), 0
    gaps = []
    for i in range(int((seconds + 0.3) * RATE_HZ)):
        bench.k += 1
        s = min(bench.k / (seconds * RATE_HZ), 1.0)  # the plan at the tick's deadline
        q = bench.q0 + delta * s * s * (3 - 2 * s)
        v = delta * 6 * s * (1 - s) / seconds
        a = delta * 6 * (1 - 2 * s) / seconds**2 if s < 1 else np.zeros(5)
        deadline = bench.t0_ns + int(bench.k * 1e9 / RATE_HZ)
        while time.monotonic_ns() < deadline + (14_000_000 if i == n_late else 0):
            time.sleep(0.0003)
        bench.hw.write(JointCommand(q, v, a, deadline))
        st = bench.hw.read(deadline)
        # The deadlines this tick overran are skipped, as the loop skips them: the one made late
        # here (14 ms: three periods), and any this process was stalled past on a busy host (a
        # stall the loop did not skip showed as a following error before the late tick, 1.2 deg).
        bench.k += (time.monotonic_ns() - deadline) * RATE_HZ // 1_000_000_000
        if st.reference_rad is not None and i > 10:
            gaps.append((i, math.degrees(np.max(np.abs(st.reference_rad - st.position_rad)))))
    worst_after = max(g for i, g in gaps if i >= n_late)
    worst_before = max(g for i, g in gaps if i < n_late)
    assert worst_before < 0.1 and worst_after < 0.3, (worst_before, worst_after)
    assert bench.arm.counters["sync_gaps"] >= 1  # the drives saw the counter jump


def _moving_then(bench, fault: CanFault, delta_deg=(30.0, 15.0, 0.0, 0.0, 0.0), seconds=1.2):
    """Start a motion, inject the fault a third of the way, tick until the master reports it."""
    delta = np.radians(delta_deg)
    bench.t0_ns, bench.k = time.monotonic_ns(), 0
    n = int(seconds * RATE_HZ)
    for i in range(3 * n):
        s = min(i / n, 1.0)
        if i == n // 3:
            bench.arm.inject(fault)
        r = bench.tick(bench.q0 + delta * s * s * (3 - 2 * s))
        if isinstance(r, Exception):
            return r, i
    raise AssertionError("the master never reported the fault")


def _stopped_on_the_line(bench, delta_deg):
    """The arm stopped along the direction it was moving (the synchronised stop)."""
    moved = bench.arm.model.theta - bench.q0
    d = np.radians(delta_deg)
    assert moved[0] > 0
    assert moved[1] / moved[0] == pytest.approx(d[1] / d[0], abs=0.02)
    return moved


def test_an_emcy_mid_move_faults_names_node_joint_and_code_and_the_arm_stops_on_its_line(bench):
    err, i = _moving_then(bench, CanFault("emcy", 0.0, node=3))
    assert re.search(r"EMCY from node 3 \(joint 3\): 0x2310 continuous over-current", str(err)), err
    bench.hw.on_error(str(err))
    bench.wait_at_rest()
    _stopped_on_the_line(bench, (30.0, 15.0, 0.0, 0.0, 0.0))
    assert bench.arm.axes[2].state == "FAULT" and bench.arm.axes[2].error_code == co.EMCY_OVER_CURRENT
    assert {bench.arm.axes[k].state for k in (0, 1, 3, 4)} == {"QUICK STOP ACTIVE"}
    # motion only after the reset: the master's recover resets the fault and enables every drive
    assert bench.hw.recover()
    assert all(ax.state == "OPERATION ENABLED" for ax in bench.arm.axes)
    bench.q0 = bench.hw.read(time.monotonic_ns()).position_rad.copy()
    out = bench.move(np.radians([-5.0, 0, 0, 0, 0]), 0.5)
    assert not isinstance(out[-1], Exception) and out[-1].faults == ()


def test_a_node_whose_heartbeat_stops_faults_the_master_and_must_reboot_before_a_reset(profile):
    bench = Bench(profile, hal={"boot_timeout_s": 0.4}).start()
    try:
        err, _ = _moving_then(bench, CanFault("heartbeat", 0.0, node=2, duration_s=2.0))
        assert re.search(r"node 2 \(joint 2\) fell silent|heartbeat of node 2 \(joint 2\) lost", str(err)), err
        silent_at = time.monotonic()
        bench.hw.on_error(str(err))
        bench.wait_at_rest()
        assert not bench.hw.recover()  # node 2 is still silent: no reset
        assert "node 2 (joint 2) does not answer" in bench.hw.error_reason
        time.sleep(max(0.0, 2.2 - (time.monotonic() - silent_at)))  # it reboots: its EDS defaults again
        assert bench.hw.recover()
        assert _sdo(bench.arm.axes[1], co.CYCLE_PERIOD_US) == 4000  # configured again
        assert all(ax.state == "OPERATION ENABLED" for ax in bench.arm.axes)
    finally:
        bench.close()


def test_bus_off_mid_move_stops_the_arm_on_the_drives_watchdog(bench):
    err, _ = _moving_then(bench, CanFault("bus-off", 0.0, duration_s=0.5))
    assert "bus silent: no frame from any node" in str(err), err
    bench.hw.on_error(str(err))
    bench.wait_at_rest()
    _stopped_on_the_line(bench, (30.0, 15.0, 0.0, 0.0, 0.0))
    time.sleep(0.6)
    assert any(ax.error_code == co.EMCY_RPDO_TIMEOUT for ax in bench.arm.axes)  # the SYNC watchdog
    assert bench.hw.recover()
    assert all(ax.state == "OPERATION ENABLED" for ax in bench.arm.axes)


def test_a_master_that_stops_sending_syncs_mid_move_is_stopped_by_the_drives(bench, profile):
    delta = np.radians([30.0, 0, 0, 0, 0])
    bench.t0_ns, bench.k = time.monotonic_ns(), 0
    for i in range(int(0.4 * RATE_HZ)):  # accelerating: then the loop dies
        s = i / RATE_HZ
        bench.tick(bench.q0 + delta * s * s)
    t_dead = time.monotonic()
    while not any(ax.state == "FAULT" for ax in bench.arm.axes):
        assert time.monotonic() - t_dead < 0.5
        time.sleep(0.002)
    detected = time.monotonic() - t_dead
    assert detected <= 12 / RATE_HZ + 0.03  # the 0x2000 watchdog: 12 periods of 4 ms
    assert bench.arm.axes[0].error_code == co.EMCY_RPDO_TIMEOUT
    bench.wait_at_rest()
    with pytest.raises(HardwareError, match="EMCY from node 1 \\(joint 1\\): 0x8250"):
        bench.hw.read(time.monotonic_ns())


def test_the_gripper_node_closes_on_a_fruit_or_on_nothing_and_opens(profile):
    """The fingers' times are the drive's own (its model clock); the master shows each state the
    drive reached within two SYNCs of it (a TPDO at the next SYNC, read at the tick after). Counted in
    ticks, not wall seconds: a host stall delays the ticks and the drive's report alike."""
    b = Bench(profile, params=SimParams(gripper_close_s=0.25, gripper_open_s=0.15)).start()
    try:
        ee, fingers = b.hw.end_effector, b.arm.model.gripper
        assert ee.read() == GripperState.OPEN

        def until(states, limit_s):
            """Tick until the master reads one of `states`: the states it read on the way, the host
            seconds it took, and the ticks it trailed the drive by."""
            t = time.monotonic()
            seen, trailed = [], 0
            while True:
                b.tick(b.q0)
                s = ee.read()
                if not seen or seen[-1] != s:
                    seen.append(s)
                if s in states:
                    return seen, time.monotonic() - t, trailed
                trailed += GripperState(fingers.state) in states
                assert time.monotonic() - t < limit_s, seen

        ee.close()
        seen, took_s, trailed = until((GripperState.HOLDING, GripperState.EMPTY), 1.0)
        assert seen[0] == GripperState.CLOSING and seen[-1] == GripperState.HOLDING
        assert took_s >= 0.25 and trailed <= 2, (took_s, trailed)
        ee.open()
        seen, took_s, trailed = until((GripperState.OPEN,), 1.0)
        assert GripperState.OPENING in seen and took_s >= 0.15 and trailed <= 2, (seen, took_s, trailed)
        b.arm.model.gripper.miss_next(True)
        ee.close()
        seen, _, _ = until((GripperState.HOLDING, GripperState.EMPTY), 1.0)
        assert seen[-1] == GripperState.EMPTY
        b.arm.inject(CanFault("gripper", 0.0))
        with pytest.raises(HardwareError, match=r"EMCY from node 6 \(gripper\): 0x5000"):
            for _ in range(20):
                r = b.tick(b.q0)
                if isinstance(r, Exception):
                    raise r
        # the EMCY may come a SYNC before the TPDO that shows the fault: within two ticks of the drive
        _, _, trailed = until((GripperState.FAULT,), 1.0)
        assert trailed <= 2, trailed
    finally:
        b.close()


def test_lost_frames_are_survived_and_counted(profile):
    b = Bench(profile, sim={"drop_fraction": 0.01, "seed": 3}).start()
    try:
        delta = np.radians([15.0, 0, 0, 0, 0])
        out = b.move(delta, 0.8)
        assert not any(isinstance(s, Exception) for s in out), out[-1]
        assert b.arm.counters["frames_dropped"] > 0 and b.arm.counters["sync_gaps"] > 0
        goal = np.rint((b.q0 + delta) / profile.rad_per_count)
        assert np.max(np.abs(out[-1].counts - goal)) <= 1
    finally:
        b.close()


def test_a_node_that_is_not_a_402_drive_is_refused_at_set_up(profile):
    b = Bench(profile)
    try:
        b.arm.axes[2].node.data_store[co.DEVICE_TYPE] = {0: struct.pack("<I", 0x000F0191)}
        with pytest.raises(HardwareError, match=r"node 3 \(joint 3\) is device type 0x000F0191, not a CiA 402"):
            b.start()
    finally:
        b.close()


def test_a_missing_node_is_named(profile):
    b = Bench(profile, hal={"gripper_node": 9, "boot_timeout_s": 0.3})
    try:
        with pytest.raises(HardwareError, match=r"node 9 \(gripper\) does not answer on virtual .* within 0.3 s"):
            b.start()
    finally:
        b.close()


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"bitrat": 500000}, r"hal.canopen: unknown setting\(s\) bitrat"),
        ({"bitrate": 300000}, r"hal.canopen.bitrate: 300000 bit/s is not a CANopen bit rate"),
        ({"node_ids": [1, 2, 3, 4, 4]}, r"node ids \[1, 2, 3, 4, 4, 6\] are not distinct"),
        ({"node_ids": [1, 2, 3]}, r"hal.canopen.node_ids: 3 ids for a 5-axis arm"),
        ({"bitrate": 125000, "rate_hz": 250.0}, r"hal.canopen.rate_hz: 250 Hz loads the 125000 bit/s bus 299%"),
        ({"interface": "carrier-pigeon"}, r"unknown python-can interface 'carrier-pigeon'"),
        ({"heartbeat_timeout_s": 0.04}, r"heartbeat_timeout_s: 0.04 s must exceed the heartbeat period"),
        ({"rate_hz": "fast"}, r"hal.canopen.rate_hz: expected float, got 'fast'"),
    ],
)
def test_bad_settings_name_the_key_the_value_and_the_limit(profile, settings, message):
    with pytest.raises(ValueError, match=message):
        CanopenSettings.from_settings(settings, profile.dof)


def test_bus_load_is_the_worst_case_bits_of_a_cycle():
    s = CanopenSettings(rate_hz=250.0, bitrate=500_000)
    # 6 RPDOs of 6 bytes (115 bits), 5 axis TPDOs of 7 (125 bits), the gripper's of 6, a 1-byte SYNC (65 bits)
    assert co.frame_bits(6) == 115 and co.frame_bits(7) == 125 and co.frame_bits(1) == 65 and co.frame_bits(8) == 135
    assert s.bus_load() == pytest.approx((7 * 115 + 5 * 125 + 65) * 250 / 500_000)


def test_the_simulated_adapter_sends_a_host_that_stops_reading_whole_frames_and_drops_whole_ones():
    """A real pty nobody reads fills; what it does not take waits in the adapter (a write it takes
    part of never cuts a frame), and past the adapter's buffer frames are dropped whole, counted."""
    master, slave, _ = open_raw_pty()
    try:
        os.set_blocking(master, False)
        bridge = SlcanBridge(can.Bus(interface="virtual", channel=f"test-{uuid.uuid4().hex[:8]}"))
        frames = [
            encode_frame(can.Message(arbitration_id=0x181, data=struct.pack("<HiH", 0x27, i, 7), is_extended_id=False))
            for i in range(3000)  # ~66 KB: past any pty's buffer and the adapter's
        ]
        for f in frames:
            bridge._write(master, f)
        dropped = bridge.counters["host_dropped"]
        assert dropped > 0 and len(bridge._to_host) == HOST_BACKLOG_FRAMES
        got = bytearray()
        os.set_blocking(slave, False)
        while True:
            try:
                chunk = os.read(slave, 65536)
            except BlockingIOError:
                chunk = b""
            if not chunk and not bridge._to_host:
                break
            got += chunk
            bridge._write(master)  # the pty has room again: what waited goes out
        lines = bytes(got).split(b"\r")[:-1]
        decoded = [decode_frame(line.decode()) for line in lines]
        assert all(m is not None for m in decoded)  # no frame cut or joined
        positions = [struct.unpack("<HiH", bytes(m.data))[1] for m in decoded]
        assert positions == sorted(positions) and len(positions) + dropped == len(frames)
        assert positions[: HOST_BACKLOG_FRAMES // 2] == list(range(HOST_BACKLOG_FRAMES // 2))  # the oldest first
    finally:
        os.close(master)
        os.close(slave)


def test_slcan_frames_and_commands_round_trip():
    msg = can.Message(arbitration_id=0x203, data=bytes([0x0F, 0, 0x10, 0x27, 0, 0]), is_extended_id=False)
    assert encode_frame(msg) == b"t20360F0010270000\r"
    back = decode_frame("t20360F0010270000")
    assert back.arbitration_id == 0x203 and bytes(back.data) == bytes(msg.data) and back.dlc == 6
    assert decode_frame("t2039") is None and decode_frame("t20320F") is None
    channel = f"test-{uuid.uuid4().hex[:8]}"
    bridge = SlcanBridge(can.Bus(interface="virtual", channel=channel))
    assert bridge.command("t0800") == b"\a"  # a frame on a closed channel
    assert bridge.command("S6") == b"\r" and bridge.bitrate == 500_000
    assert bridge.command("O") == b"\r" and bridge.command("S8") == b"\a"  # no bit rate change while open
    assert bridge.command("t0800") == b"z\r" and bridge.command("V") == b"V1013\r"
    assert bridge.command("Q") == b"\a"
