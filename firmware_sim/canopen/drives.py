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
from canopen.sdo import SdoAbortedError

from firmware_sim.canopen.faults import CanFault
from firmware_sim.stream import SlotSchedule, StreamInterpolator
from mk2spec import canopen as co
from mk2spec.model import MOVING_RAD_S, Mk2Model, SimParams
from mk2spec.robot.profile import RobotProfile

PHYSICS_PERIOD_S = 0.001
DEFAULT_CYCLE_US = 4000  # until the master writes 0x1006
# A SYNC read this many periods after its slot restarts the drives' schedule from it (the SYNC
# watchdog of the cart: 12 periods; later than that the drive has faulted anyway).
SCHEDULE_RESTART_PERIODS = 12
SDO_ABORT_VALUE_RANGE = 0x06090030

_I32 = struct.Struct("<i")
_U16 = struct.Struct("<H")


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


class _Drive:
    """One node: its LocalNode, its CiA 402 state machine, its PDOs."""

    eds = co.AXIS_EDS

    def __init__(self, arm: SimulatedCanopenArm, node_id: int):
        self.arm = arm
        self.id = node_id
        self.node = canopen.LocalNode(node_id, co.eds_path(self.eds))
        self.state = "SWITCH ON DISABLED"
        self.controlword = 0
        self.error_code = 0
        self.mode = 0
        self.silent_until: float | None = None  # a node fallen silent (heartbeat fault)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.node.rpdo[1].add_callback(self._on_rpdo)
        self.rpdo_seen = False

    # --- NMT -------------------------------------------------------------------------------------
    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL" and self.silent_until is None

    def boot(self) -> None:
        """Power-up or reset: the EDS defaults, a boot-up message, pre-operational, heartbeat on."""
        self.node.data_store.clear()
        self.state, self.controlword, self.error_code = "SWITCH ON DISABLED", 0, 0
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        if self.arm.heartbeat_ms is not None:
            self.node.data_store.setdefault(co.HEARTBEAT_PRODUCER_MS, {})[0] = _U16.pack(self.arm.heartbeat_ms)
        self.node.nmt.send_command(0x81)  # INITIALISING: the boot-up message
        self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: the heartbeat producer starts

    def on_start(self) -> None:
        """NMT start: the PDO configuration the master wrote takes effect."""
        self.node.tpdo.read(from_od=False)
        self.node.rpdo.read(from_od=False)

    # --- object dictionary --------------------------------------------------------------------------
    def statusword(self) -> int:
        mask_value = co.STATE_PATTERNS.get(self.state, (0, 0))[1]
        sw = mask_value | co.SW_REMOTE
        if self.state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE"):
            sw |= co.SW_VOLTAGE_ENABLED
        return sw

    def position_counts(self) -> int:
        raise NotImplementedError

    def _on_read(self, index: int, subindex: int, od):
        if index == co.STATUSWORD:
            return self.statusword()
        if index == co.POSITION_ACTUAL:
            return self.position_counts()
        if index == co.ERROR_CODE:
            return self.error_code
        if index == co.MODES_DISPLAY:
            return self.mode
        if index == co.SAMPLE_SYNC_COUNTER:
            return self.arm.sample_counter
        return None

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if index == co.CONTROLWORD:
            self.arm._locked(self.apply_controlword, _U16.unpack(data)[0])
        elif index == co.MODES_OF_OPERATION:
            mode = struct.unpack("<b", data)[0]
            if mode != self.supported_mode:
                raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
            self.mode = mode

    def _on_rpdo(self, pdo) -> None:
        if not self.operational:
            return
        values = {var.index: var.raw for var in pdo}
        with self.arm.lock:
            self.rpdo_seen = True
            if co.TARGET_POSITION in values:
                self.on_target(int(values[co.TARGET_POSITION]))
            if co.CONTROLWORD in values:
                self.apply_controlword(int(values[co.CONTROLWORD]))

    def transmit_tpdo(self) -> None:
        pdo = self.node.tpdo[1]
        if not pdo.enabled:
            return
        for var in pdo:
            value = self._on_read(var.index, var.subindex, None)
            if value is not None:
                var.raw = value
        pdo.transmit()

    # --- CiA 402 ------------------------------------------------------------------------------------
    def apply_controlword(self, cw: int) -> None:
        prev, self.controlword = self.controlword, cw
        s = self.state
        if s == "FAULT":
            if cw & co.CW_FAULT_RESET and not prev & co.CW_FAULT_RESET:
                self.fault_reset()
            return
        if s in ("NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE"):
            return
        new = s
        if cw & 0x82 == 0x00:  # disable voltage (transitions 7, 9, 10, 12)
            new = "SWITCH ON DISABLED"
        elif cw & 0x86 == 0x02:  # quick stop (11; 7 and 10 from the states without power)
            new = "QUICK STOP ACTIVE" if s == "OPERATION ENABLED" else "SWITCH ON DISABLED"
            if s == "QUICK STOP ACTIVE":
                new = s
        elif cw & 0x87 == 0x06:  # shutdown (2, 6, 8)
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                new = "READY TO SWITCH ON"
        elif cw & 0x8F == 0x07:  # switch on, or disable operation (3, 5)
            if s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                new = "SWITCHED ON"
        elif cw & 0x8F == 0x0F:  # enable operation (4, 16; 3 and 4 at once)
            if s in ("SWITCHED ON", "READY TO SWITCH ON", "QUICK STOP ACTIVE") and self.can_enable():
                new = "OPERATION ENABLED"
        if new != s:
            self.enter(new)

    def enter(self, state: str) -> None:
        was = self.state
        self.state = state
        if was == "OPERATION ENABLED" and state != "OPERATION ENABLED":
            self.on_disabled(quick_stop=state == "QUICK STOP ACTIVE")
        if state == "OPERATION ENABLED" and was != state:
            self.on_enabled()

    def fault(self, code: int) -> None:
        """The drive faults: FAULT with its error code, EMCY; the arm stops with it."""
        if self.state == "FAULT":
            return
        self.error_code = code
        self.enter("FAULT")
        self.node.emcy.send(code, 0x01)
        self.arm.stop_arm(self)

    def fault_reset(self) -> None:
        if self.arm.at_rest():
            self.error_code = 0
            self.state = "SWITCH ON DISABLED"
            self.arm.release()

    # hooks
    supported_mode = co.MODE_CSP

    def can_enable(self) -> bool:
        return True

    def on_target(self, target: int) -> None: ...

    def on_enabled(self) -> None: ...

    def on_disabled(self, quick_stop: bool) -> None: ...


class AxisDrive(_Drive):
    """One MK2 joint behind a CiA 402 drive in cyclic synchronous position mode."""

    def __init__(self, arm: SimulatedCanopenArm, joint: int, node_id: int):
        super().__init__(arm, node_id)
        self.joint = joint
        self.target_counts: int | None = None
        self.hold_counts = int(arm.model.counts[joint])
        self.missed_periods = 0
        self.limited = False

    def position_counts(self) -> int:
        """The encoder; in a SYNC's TPDO, as it was at the SYNC's slot (sample_lag_s before now)."""
        m, lag = self.arm.model, self.arm.sample_lag_s
        if not lag:
            return int(m.counts[self.joint])
        return int(round(m.counts[self.joint] - m.omega[self.joint] * lag / m.rad_per_count[self.joint]))

    def _limits(self) -> tuple[int, int]:
        """0x607D, as the master wrote it (else the EDS default: no limit)."""
        store = self.node.data_store.get(co.SOFTWARE_POSITION_LIMIT, {})
        od = self.node.object_dictionary[co.SOFTWARE_POSITION_LIMIT]
        lo, hi = (_I32.unpack(store[k])[0] if k in store else int(od[k].default) for k in (1, 2))
        return lo, hi

    def on_target(self, target: int) -> None:
        """A target beyond the software position limits is held at the limit (statusword bit 11)."""
        lo, hi = self._limits()
        self.limited = not lo <= target <= hi
        self.target_counts = min(max(target, lo), hi)

    def can_enable(self) -> bool:
        """An axis follows targets again only once the arm's stop is cleared (at rest, no FAULT)."""
        return self.arm.release()

    def on_enabled(self) -> None:
        self.missed_periods = 0
        if self.target_counts is None:
            self.target_counts = self.position_counts()

    def on_disabled(self, quick_stop: bool) -> None:
        self.hold_counts = self.position_counts()
        if self.arm.moving():
            self.arm.stop_arm(None)  # a drive disabled mid-move halts the arm

    def command_counts(self) -> int:
        """What this axis follows from this SYNC on."""
        if self.state == "OPERATION ENABLED" and self.target_counts is not None:
            return self.target_counts
        return self.hold_counts

    def statusword(self) -> int:
        sw = super().statusword()
        if self.state == "OPERATION ENABLED":
            sw |= co.SW_TARGET_IGNORED  # in CSP: 1 = following the targets
        if self.limited:
            sw |= co.SW_INTERNAL_LIMIT
        return sw


class GripperDrive(_Drive):
    """The fingers behind a CiA 402 drive in profile position mode; the model's gripper times them."""

    eds = co.GRIPPER_EDS
    supported_mode = co.MODE_PROFILE_POSITION

    def __init__(self, arm: SimulatedCanopenArm, node_id: int):
        super().__init__(arm, node_id)
        self.target_um = co.FINGERS_OPEN_UM
        self.acknowledged = False
        self._from_um = co.FINGERS_OPEN_UM

    @property
    def model(self):
        return self.arm.model.gripper

    def position_counts(self) -> int:
        g, t = self.model, self.arm.model.t
        if g.state == "open":
            return co.FINGERS_OPEN_UM
        if g.state == "holding":
            return co.OBJECT_WIDTH_UM
        if g.state == "empty":
            return co.FINGERS_CLOSED_UM
        if g.state in ("closing", "opening") and g.changed_s is not None:
            span = g.close_s if g.state == "closing" else g.open_s
            frac = min(max((t - g.changed_s) / span, 0.0), 1.0)
            end = co.OBJECT_WIDTH_UM if g.state == "closing" else co.FINGERS_OPEN_UM
            return int(round(self._from_um + (end - self._from_um) * frac))
        return self._from_um

    def apply_controlword(self, cw: int) -> None:
        rising = cw & co.CW_NEW_SET_POINT and not self.controlword & co.CW_NEW_SET_POINT
        super().apply_controlword(cw)
        if not cw & co.CW_NEW_SET_POINT:
            self.acknowledged = False
        elif rising and self.state == "OPERATION ENABLED":
            opening = self.position_counts()
            close = self.target_um < opening
            self._from_um = opening
            self.model.command(close, self.arm.model.t)
            self.acknowledged = True

    def on_target(self, target: int) -> None:
        self.target_um = target

    def statusword(self) -> int:
        sw = super().statusword()
        if self.acknowledged:
            sw |= co.SW_SET_POINT_ACK
        if self.model.state in ("open", "holding", "empty"):
            sw |= co.SW_TARGET_REACHED
        return sw

    def fault_reset(self) -> None:
        if self.model.state == "fault":
            self.model.reset()
        self.error_code = 0
        self.state = "SWITCH ON DISABLED"

    def fault(self, code: int) -> None:
        """A gripper fault stops the fingers, not the arm."""
        if self.state == "FAULT":
            return
        self.model.inject_fault("GRIPPER", self.arm.model.t)
        self.error_code = code
        self.enter("FAULT")
        self.node.emcy.send(code, 0x01)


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
    ):
        if len(node_ids) != profile.dof:
            raise ValueError(f"canopen sim: {len(node_ids)} axis node ids for a {profile.dof}-axis profile")
        self.lock = threading.RLock()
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
            self._last_sync_s = now
            gap = 1
            counter = data[0] if data else None
            if counter is not None and self._last_counter is not None:
                raw = self.axes[0].node.data_store.get(co.SYNC_COUNTER_OVERFLOW, {}).get(0)
                overflow = raw[0] if raw else 240
                gap = (counter - self._last_counter) % overflow or overflow
                if gap > 1:
                    self.counters["sync_gaps"] += 1
            self._last_counter = counter
            self.sample_counter = counter or 0  # 0x2002 of the TPDOs this SYNC sends
            cycle = self._cycle_s()
            if self._interp is None or abs(self._interp.period_s - cycle) > 1e-9:
                self._interp = StreamInterpolator(cycle)
                self._slots = SlotSchedule(cycle, restart_periods=SCHEDULE_RESTART_PERIODS)
            applies_s = self._slots.applies_at(t, gap)
            # A drive samples its encoder at the SYNC. This process may read the SYNC late (not
            # scheduled on a loaded machine: the frames wait in the adapter's pty): its TPDOs then
            # carry the position as it was at the SYNC's slot, not as it is when it got to it.
            self.sample_lag_s = max(0.0, t - self._slots.slot)
            try:
                for d in self.drives:
                    if d.operational:
                        d.transmit_tpdo()
                        self.counters["tpdos"] += 1
            finally:
                self.sample_lag_s = 0.0
            self._watch_targets(gap)
            targets = [ax.command_counts() for ax in self.axes]
            if self._last_targets is not None and self.motion_started_s is None and targets != self._last_targets:
                self.motion_started_s = now
            self._last_targets = targets
            q = np.array(targets, dtype=float) * self.model.rad_per_count
            p, v, a = self._interp.push(q, gap)
            self.model.set_setpoint(p, v, a, stamp_s=applies_s)

    def _watch_targets(self, gap: int) -> None:
        """Every enabled axis must have had its target since the last SYNC."""
        for ax in self.axes:
            if ax.state == "OPERATION ENABLED":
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
        while not self._stop.wait(PHYSICS_PERIOD_S):
            with self.lock:
                now = self.clock()
                self.model.advance_to(now - self._t0)
                self._check_sync(now)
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

    def _check_sync(self, now: float) -> None:
        if self._last_sync_s is None:
            return
        silent_s = now - self._last_sync_s
        for ax in self.axes:
            if ax.state == "OPERATION ENABLED" and silent_s > self._watchdog_periods(ax) * self._cycle_s():
                ax.fault(co.EMCY_RPDO_TIMEOUT)

    def close(self) -> None:
        self._stop.set()
        self._physics.join(timeout=2)
        for d in self.drives:
            d.node.nmt.stop_heartbeat()
        self.network.disconnect()
