"""The simulated CANopen arm: the five axes as CiA 402 servo drives and the gripper as a CiA 402
finger drive, each a canopen LocalNode (object dictionary from the shipped EDS, SDO server, NMT
slave with its heartbeat producer, EMCY producer) on one python-can bus, over the one physics model
the serial controller uses (mk2spec.model.Mk2Model).

Axes (cyclic synchronous position, 0x6060 = 8): every SYNC each operational node sends its TPDO1
(statusword, position actual sampled at the SYNC) and takes the target its RPDO1 brought since the
last SYNC. The drives interpolate the targets as the serial controller's stream mode does
(firmware_sim.stream: one period of latency, velocity and acceleration feed-forward of the parabola
through the last three targets, gaps from the SYNC counter); an axis not in Operation enabled holds
where it is. Each drive watches the SYNC and its targets: none for `0x2000` periods of the cycle
(0x1006) while enabled -> FAULT 0x8250 and EMCY.

One arm, one stop: a fault in any drive (its EMCY, its node falling silent or rebooting, a lost
SYNC) stops the whole arm with the model's synchronised stop (every link decelerating for the
same time, so the arm stops on the line it was on), as drives wired to one quick-stop chain do;
the faulted drive reports FAULT, the others QUICK STOP ACTIVE (EMCY 0xFF00). A fault reset is
taken only once the arm is at rest.

The gripper (profile position, 0x6060 = 1): a rising edge of controlword bit 4 takes the target
(0x607A, finger opening in um): below the fingers' opening closes, above opens; bit 12
acknowledges it, bit 10 says the fingers came to rest; position actual is the opening, which stops
at the object's width on a fruit (mk2spec.canopen) and at 0 on nothing. Times and the miss rate
are the model's gripper (mk2spec.gripper).

Faults (firmware_sim.canopen.faults) and lost frames (a fraction of the PDOs and SYNCs, both ways)
are applied by the network's own filter (`_SimNetwork`), so they act on any transport.
"""

from __future__ import annotations

import random
import struct
import threading
import time

import canopen
import numpy as np

from firmware_sim.canopen.faults import CanFault
from firmware_sim.canopen.nodes import AxisDrive, GripperDrive, _Drive
from firmware_sim.punctuality import StallWatch
from firmware_sim.record_ring import RecordRing
from firmware_sim.stream import SlotSchedule, StreamInterpolator
from mk2spec import canopen as co
from mk2spec.model import FAULT_UNDERRUN, MOVING_RAD_S, Mk2Model, SimParams
from mk2spec.robot.profile import RobotProfile

PHYSICS_PERIOD_S = 0.001
DEFAULT_CYCLE_US = 4000  # until the master writes 0x1006
# A SYNC read this many periods after its slot restarts the drives' schedule from it (the SYNC
# watchdog of the cart: 12 periods; later than that the drive has faulted anyway).
SCHEDULE_RESTART_PERIODS = 12


class _SimNetwork(canopen.Network):
    """A canopen Network whose frames pass the arm's filter: bus-off, silent nodes, lost PDOs."""

    def __init__(self, bus, arm: SimulatedCanopenArm):
        super().__init__(bus)
        self.arm = arm

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.arm._passes(can_id, incoming=True):
            super().notify(can_id, data, timestamp)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if self.arm._passes(can_id, incoming=False):
            super().send_message(can_id, data, remote)


class SimulatedCanopenArm:
    """The arm's six nodes on `bus` (python-can), the physics stepped by a thread of its own."""

    def __init__(
        self,
        profile: RobotProfile,
        bus,
        params: SimParams = SimParams(),
        faults: tuple[CanFault, ...] = (),
        drop_fraction: float = 0.0,
        seed: int = 0,
        heartbeat_ms: int | None = None,
        node_ids: tuple[int, ...] = co.AXIS_NODE_IDS,
        gripper_id: int | None = co.GRIPPER_NODE_ID,
        clock=time.monotonic,
        ip_supported: bool = True,
    ):
        if len(node_ids) != profile.dof:
            raise ValueError(f"canopen sim: {len(node_ids)} axis node ids for a {profile.dof}-axis profile")
        self.lock = threading.RLock()
        self.ip_supported = ip_supported  # 0x6502 bit 6: off, the drives offer CSP alone
        self.ip: RecordRing | None = None  # the interpolated position mode buffer, from its first enable
        self._ip_was_active = False
        self._underrun_told = False
        self._halt_asked = False  # the axes' controlword bit 8 at the last SYNC
        self.model = Mk2Model(profile, params)
        self.clock = clock
        self._t0 = clock()
        self.heartbeat_ms = heartbeat_ms
        self.drop_fraction = drop_fraction
        self._rng = random.Random(seed)
        self.faults = sorted(faults, key=lambda f: f.at_s)
        self.fired: list[CanFault] = []
        self.bus_off_until: float | None = None
        self.motion_started_s: float | None = None
        self.counters = {"syncs": 0, "sync_gaps": 0, "tpdos": 0, "rpdos_dropped": 0, "frames_dropped": 0}
        self.axes = [AxisDrive(self, j, nid) for j, nid in enumerate(node_ids)]
        self.gripper = GripperDrive(self, gripper_id) if gripper_id else None
        self.drives: list[_Drive] = [*self.axes, *([self.gripper] if self.gripper else [])]
        self._by_id = {d.id: d for d in self.drives}
        self._interp: StreamInterpolator | None = None
        self._slots: SlotSchedule | None = None
        self._last_counter: int | None = None
        self.sample_counter = 0
        self.sample_lag_s = 0.0  # while a SYNC's TPDOs go out: how long after its slot it is read
        self._last_sync_s: float | None = None
        self._sync_watch = StallWatch("SYNCs read", 0.03)
        self._last_targets: list[int] | None = None
        self.network = _SimNetwork(bus, self)
        for d in self.drives:
            self.network.add_node(d.node)
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0, self._on_nmt)
        self.network.connect()
        with self.lock:
            for d in self.drives:
                d.boot()
        self._stop = threading.Event()
        self._physics = threading.Thread(target=self._run_physics, name="canopen-sim-physics", daemon=True)
        self._physics.start()

    @property
    def clock_origin_s(self) -> float:
        """The clock's time of the model's t = 0."""
        return self._t0

    # --- the filter ------------------------------------------------------------------------------
    def _passes(self, can_id: int, incoming: bool) -> bool:
        now = self.clock()
        if self.bus_off_until is not None:
            if now < self.bus_off_until:
                self.counters["frames_dropped"] += 1
                return False
            self._bus_back()
        function, node_id = can_id & 0x780, can_id & 0x7F
        drive = self._by_id.get(node_id)
        if drive is not None and drive.silent_until is not None and function != 0:
            return False
        if self.drop_fraction and (function in (0x180, 0x200) or can_id == 0x80):
            if self._rng.random() < self.drop_fraction:
                self.counters["frames_dropped"] += 1
                return False
        return True

    def is_bus_off(self) -> bool:
        return self.bus_off_until is not None and self.clock() < self.bus_off_until

    def _locked(self, fn, *args):
        with self.lock:
            return fn(*args)

    # --- SYNC: the cyclic exchange ------------------------------------------------------------------
    def _cycle_s(self) -> float:
        raw = self.axes[0].node.data_store.get(co.CYCLE_PERIOD_US, {}).get(0)
        us = struct.unpack("<I", raw)[0] if raw else 0
        return (us or DEFAULT_CYCLE_US) * 1e-6

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            now = self.clock()
            t = now - self._t0
            self.model.advance_to(t)
            self.counters["syncs"] += 1
            self._sync_watch.beat()
            self._last_sync_s = now
            gap = 1
            counter = data[0] if data else None
            if counter is not None and self._last_counter is not None:
                raw = self.axes[0].node.data_store.get(co.SYNC_COUNTER_OVERFLOW, {}).get(0)
                overflow = raw[0] if raw else co.SYNC_COUNTER_MAX
                gap = (counter - self._last_counter) % overflow or overflow
                if gap > 1:
                    self.counters["sync_gaps"] += 1
            self._last_counter = counter
            self.sample_counter = counter or 0  # 0x2002 of the TPDOs this SYNC sends
            if self.ip is not None and all(ax.mode == co.MODE_IP for ax in self.axes):
                self._ip_sync(counter, t)
            else:
                self._csp_sync(gap, t, now)

    def _transmit_tpdos(self, lag_s: float) -> None:
        """Every operational node's TPDO1. A drive samples its encoder at the SYNC. This process
        may read the SYNC late (not scheduled on a loaded machine: the frames wait in the adapter's
        pty): its TPDOs then carry the position as it was at the SYNC's slot (`lag_s` ago)."""
        self.sample_lag_s = max(0.0, lag_s)
        try:
            for d in self.drives:
                if d.operational:
                    d.transmit_tpdo()
                    self.counters["tpdos"] += 1
        finally:
            self.sample_lag_s = 0.0

    def _csp_sync(self, gap: int, t: float, now: float) -> None:
        """Cyclic synchronous position: the targets since the last SYNC, one period on (module
        docstring)."""
        cycle = self._cycle_s()
        if self._interp is None or abs(self._interp.period_s - cycle) > 1e-9:
            self._interp = StreamInterpolator(cycle)
            self._slots = SlotSchedule(cycle, restart_periods=SCHEDULE_RESTART_PERIODS)
        applies_s = self._slots.applies_at(t, gap)
        self._transmit_tpdos(t - self._slots.slot)
        self._watch_targets(gap)
        targets = [ax.command_counts() for ax in self.axes]
        if self._last_targets is not None and self.motion_started_s is None and targets != self._last_targets:
            self.motion_started_s = now
        self._last_targets = targets
        q = np.array(targets, dtype=float) * self.model.rad_per_count
        p, v, a = self._interp.push(q, gap)
        self.model.set_setpoint(p, v, a, stamp_s=applies_s)

    def _ip_sync(self, counter: int | None, t: float) -> None:
        """Interpolated position: the SYNC locks the buffer's clock (and its TPDOs sample the arm);
        the records staged since the last SYNC take effect; the rows run on the clock, SYNC or not."""
        ip = self.ip
        tick = ip.clock.on_tick(counter, t) if counter is not None else None
        lag = t - ip.clock.time_of(tick) if tick is not None else 0.0
        self._transmit_tpdos(lag)
        active = all(ax.ip_active for ax in self.axes)
        halt = active and any(ax.controlword & co.CW_HALT for ax in self.axes)
        if halt and not self._halt_asked and counter is not None:
            self.model.halt_on_path(ip.halt_time(counter, t))  # from this SYNC's row: the stop on the path
        self._halt_asked = halt
        takes_records = ip.through_halt(self.model, t, held=halt)
        if active:
            if self.motion_started_s is None and self.moving():
                self.motion_started_s = self.clock()
            if takes_records:
                ip.commit(t, self.model.write_rows)
        elif self._ip_was_active or not self.model.buffered:
            # Not following the buffer (yet, or any more): hold where the arm is.
            for ax in self.axes:
                ax.target_counts = ax.hold_counts = ax.position_counts()
            ip.clear()
            self.model.set_setpoint(self.model.counts * self.model.rad_per_count)
        self._ip_was_active = active

    def ip_enable(self, axis: int, enabled: bool) -> None:
        """0x60C4 sub 6 of an axis: 1 takes records (the buffer made for the periods the master set),
        0 clears its records and refuses more."""
        cycle = self._cycle_s()
        record_s = self._ip_period_s()
        ticks = max(1, round(record_s / cycle))
        if self.ip is None or abs(self.ip.period_s - cycle) > 1e-9 or self.ip.record_ticks != ticks:
            self.ip = RecordRing(len(self.axes), cycle, ticks, self.model.rad_per_count)
        self.ip.enabled[axis] = enabled
        self.ip.clear(axis)
        if not enabled:
            self.ip.restart_clock()  # the master starts its ticks again (its set-up): lock afresh

    def _ip_period_s(self) -> float:
        store = self.axes[0].node.data_store.get(co.IP_TIME_PERIOD, {})
        od = self.axes[0].node.object_dictionary[co.IP_TIME_PERIOD]
        value = store[1][0] if 1 in store else int(od[1].default)
        index = struct.unpack("<b", store[2])[0] if 2 in store else int(od[2].default)
        return value * 10.0**index

    def ip_stage(self, axis: int, counter: int, counts: int) -> None:
        if self.ip is not None:
            self.ip.stage(axis, counter, counts)

    def ip_fill_records(self) -> int:
        if self.ip is None:
            return 0
        return min(self.ip.fill_records(self.clock() - self._t0), 255)

    def _watch_targets(self, gap: int) -> None:
        """Every enabled axis must have had its target since the last SYNC."""
        for ax in self.axes:
            if ax.state == "OPERATION ENABLED" and ax.mode != co.MODE_IP:
                ax.missed_periods = 0 if ax.rpdo_seen else ax.missed_periods + gap
                if ax.missed_periods > self._watchdog_periods(ax):
                    ax.fault(co.EMCY_RPDO_TIMEOUT)
            ax.rpdo_seen = False

    def _watchdog_periods(self, drive: _Drive) -> int:
        raw = drive.node.data_store.get(co.SYNC_WATCHDOG_PERIODS, {}).get(0)
        return raw[0] if raw else int(drive.node.object_dictionary[co.SYNC_WATCHDOG_PERIODS].default)

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) < 2:
            return
        command, target = data[0], data[1]
        with self.lock:
            for d in self.drives:
                if target not in (0, d.id) or d.silent_until is not None:
                    continue
                if command == 0x01:
                    d.on_start()
                elif command in (0x81, 0x82):
                    self._reboot(d)

    # --- the arm ----------------------------------------------------------------------------------
    @property
    def halt_taken(self) -> bool:
        """The axes' halt bit taken at a SYNC (its TPDOs go out before it is: bit 10 waits a SYNC)."""
        return self._halt_asked

    def moving(self) -> bool:
        return bool(np.any(np.abs(self.model.omega) > MOVING_RAD_S))

    def at_rest(self) -> bool:
        return not self.moving()

    def stop_arm(self, faulted: _Drive | None) -> None:
        """One stop for the arm: the synchronised stop along the line; the other enabled drives
        report QUICK STOP ACTIVE (EMCY 0xFF00) when `faulted` is a drive."""
        self.model.start_protective_stop("DRIVE FAULT" if faulted is not None else None)
        if faulted is None:
            return
        for ax in self.axes:
            if ax is not faulted and ax.state == "OPERATION ENABLED":
                ax.enter("QUICK STOP ACTIVE")
                if ax.operational:
                    ax.node.emcy.send(co.EMCY_STOPPED_BY_ARM, 0x80)

    def release(self) -> bool:
        """Clear the arm's stop once it is at rest and no axis is in FAULT."""
        if any(ax.state == "FAULT" for ax in self.axes):
            return False
        if not self.model.protective_stop:
            return True
        return self.model.reset()

    def _reboot(self, d: _Drive) -> None:
        if d in self.axes and self.moving():
            self.stop_arm(d)
        if isinstance(d, AxisDrive):
            d.hold_counts = d.position_counts()
            d.target_counts = None
        d.node.nmt.stop_heartbeat()
        d.boot()
        if self.model.protective_stop and self.at_rest():
            self.release()

    def _bus_back(self) -> None:
        """The bus recovers from bus-off: the nodes report it (EMCY 0x8140) and beat again."""
        self.bus_off_until = None
        for d in self.drives:
            if d.silent_until is None:
                d.node.nmt.start_heartbeat(d.node.sdo[co.HEARTBEAT_PRODUCER_MS].raw)
                d.node.emcy.send(co.EMCY_BUS_OFF_RECOVERED, 0x10)

    # --- faults -----------------------------------------------------------------------------------
    def inject(self, fault: CanFault) -> None:
        with self.lock:
            self._fire(fault)

    def _fire(self, f: CanFault) -> None:
        self.fired.append(f)
        now = self.clock()
        drive = self._by_id.get(f.node) if f.node is not None else None
        if f.node is not None and drive is None:
            raise ValueError(f"canopen sim fault {f.kind}: no node {f.node}")
        if f.kind == "bus-off":
            self.bus_off_until = now + f.duration_s
            for d in self.drives:
                d.node.nmt.stop_heartbeat()
        elif f.kind == "heartbeat":
            drive.silent_until = now + f.duration_s
            drive.node.nmt.stop_heartbeat()
            if isinstance(drive, AxisDrive):
                self.stop_arm(drive)  # a dead drive's power stage is off: the arm stops
                drive.state = "NOT READY TO SWITCH ON"
        elif f.kind == "emcy":
            drive.fault(co.EMCY_OVER_CURRENT)
        elif f.kind == "reboot":
            self._reboot(drive)
        elif f.kind == "gripper" and self.gripper is not None:
            self.gripper.fault(co.EMCY_GRIPPER)

    def _run_physics(self) -> None:
        watch = StallWatch("canopen physics", 0.02)
        while not self._stop.wait(PHYSICS_PERIOD_S):
            watch.beat()
            with self.lock:
                now = self.clock()
                self.model.advance_to(now - self._t0)
                self._check_sync(now)
                self._check_underrun()
                for d in self.drives:
                    if d.silent_until is not None and now >= d.silent_until:
                        d.silent_until = None
                        self._reboot(d)
                if self.bus_off_until is not None and now >= self.bus_off_until:
                    self._bus_back()
                while self.faults and self.motion_started_s is not None:
                    if now - self.motion_started_s < self.faults[0].at_s:
                        break
                    self._fire(self.faults.pop(0))

    def _check_underrun(self) -> None:
        """The buffer ran dry while the arm moved (the model brakes it along the rows): the first
        axis following the buffer faults with EMCY 0xFF10, the others stop with the arm."""
        if FAULT_UNDERRUN not in self.model.faults:
            self._underrun_told = False
            return
        if not self._underrun_told:
            self._underrun_told = True
            following = [ax for ax in self.axes if ax.ip_active]
            if following:
                following[0].fault(co.EMCY_IP_UNDERRUN)

    def _check_sync(self, now: float) -> None:
        if self._last_sync_s is None:
            return
        silent_s = now - self._last_sync_s
        for ax in self.axes:
            if ax.mode == co.MODE_IP:
                continue  # its buffer holds the future: running dry is UNDERRUN, not a lost SYNC
            if ax.state == "OPERATION ENABLED" and silent_s > self._watchdog_periods(ax) * self._cycle_s():
                ax.fault(co.EMCY_RPDO_TIMEOUT)

    def close(self) -> None:
        self._stop.set()
        self._physics.join(timeout=2)
        for d in self.drives:
            d.node.nmt.stop_heartbeat()
        self.network.disconnect()
