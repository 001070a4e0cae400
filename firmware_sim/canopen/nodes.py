"""The simulated arm's nodes: a CiA 402 servo drive per axis, in interpolated position mode (0x6060
= 7, its buffer in firmware_sim.record_ring) or cyclic synchronous position (8), and the
gripper's finger drive in profile position mode (1). Each is a canopen LocalNode (object dictionary
from the shipped EDS, SDO server, NMT slave with its heartbeat producer, EMCY producer) over the arm
they belong to (firmware_sim.canopen.drives), which holds the one physics model and the clock.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

import canopen
from canopen.sdo import SdoAbortedError

from mk2spec import canopen as co

if TYPE_CHECKING:
    from firmware_sim.canopen.drives import SimulatedCanopenArm

SDO_ABORT_VALUE_RANGE = 0x06090030

_I32 = struct.Struct("<i")
_U16 = struct.Struct("<H")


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
        if index == co.SUPPORTED_DRIVE_MODES:
            return self.supported_modes_bits()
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
            if mode not in self.supported_modes():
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
    def supported_modes(self) -> tuple[int, ...]:
        return (co.MODE_CSP,)

    def supported_modes_bits(self) -> int:
        bits = {co.MODE_PROFILE_POSITION: co.SUPPORTS_PP, co.MODE_IP: co.SUPPORTS_IP, co.MODE_CSP: co.SUPPORTS_CSP}
        return sum(bits[m] for m in self.supported_modes())

    def can_enable(self) -> bool:
        return True

    def on_target(self, target: int) -> None: ...

    def on_enabled(self) -> None: ...

    def on_disabled(self, quick_stop: bool) -> None: ...


class AxisDrive(_Drive):
    """One MK2 joint behind a CiA 402 drive: interpolated position mode (its records into the arm's
    buffer, firmware_sim.record_ring) where the arm offers it, else cyclic synchronous."""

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
        return int(m.counts[self.joint] if not lag else m.counts_at(m.t - lag)[self.joint])

    def _limits(self) -> tuple[int, int]:
        """0x607D, as the master wrote it (else the EDS default: no limit)."""
        store = self.node.data_store.get(co.SOFTWARE_POSITION_LIMIT, {})
        od = self.node.object_dictionary[co.SOFTWARE_POSITION_LIMIT]
        lo, hi = (_I32.unpack(store[k])[0] if k in store else int(od[k].default) for k in (1, 2))
        return lo, hi

    def supported_modes(self) -> tuple[int, ...]:
        return (co.MODE_IP, co.MODE_CSP) if self.arm.ip_supported else (co.MODE_CSP,)

    @property
    def ip_active(self) -> bool:
        """Interpolated position, Operation enabled, controlword bit 4: following the buffer."""
        enabled = self.state == "OPERATION ENABLED"
        return self.mode == co.MODE_IP and enabled and bool(self.controlword & co.CW_ENABLE_IP)

    def _on_read(self, index: int, subindex: int, od):
        if index == co.IP_FILL_RECORDS or (index == co.IP_DATA_CONFIG and subindex == co.IP_CONFIG_ACTUAL_SIZE):
            return self.arm.ip_fill_records()
        return super()._on_read(index, subindex, od)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if index == co.IP_DATA_CONFIG and subindex == co.IP_CONFIG_CLEAR:
            self.arm._locked(self.arm.ip_enable, self.joint, bool(data[0]))
        elif index == co.IP_DATA_CONFIG and subindex == co.IP_CONFIG_ORGANISATION:
            if data[0] != co.IP_ORGANISATION_RING:
                raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
        elif index == co.IP_SUBMODE and struct.unpack("<h", data)[0] != co.IP_SUBMODE_CATMULL_ROM:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
        elif index == co.HALT_OPTION and struct.unpack("<h", data)[0] != co.HALT_ON_PATH:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)  # only the stop on the buffer's path
        super()._on_write(index, subindex, od, data)

    def _on_rpdo(self, pdo) -> None:
        if self.mode != co.MODE_IP:
            return super()._on_rpdo(pdo)
        if not self.operational:
            return
        values = {var.index: var.raw for var in pdo}
        with self.arm.lock:
            self.rpdo_seen = True
            if co.CONTROLWORD in values:
                self.apply_controlword(int(values[co.CONTROLWORD]))
            halted = bool(self.controlword & co.CW_HALT)  # a halt: the buffer's brake; records unused
            if self.ip_active and not halted and co.IP_DATA_RECORD in values and co.IP_RECORD_SYNC in values:
                lo, hi = self._limits()
                record = int(values[co.IP_DATA_RECORD])
                self.limited = not lo <= record <= hi  # held at the limit, as a CSP target is
                self.arm.ip_stage(self.joint, int(values[co.IP_RECORD_SYNC]), min(max(record, lo), hi))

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
        if self.mode == co.MODE_IP:
            sw |= co.SW_IP_ACTIVE if self.ip_active else 0
            if self.controlword & co.CW_HALT and self.arm.halt_taken and not self.arm.model.halting:
                sw |= co.SW_TARGET_REACHED  # halted: at rest on the path
        elif self.state == "OPERATION ENABLED":
            sw |= co.SW_TARGET_IGNORED  # in CSP: 1 = following the targets
        if self.limited:
            sw |= co.SW_INTERNAL_LIMIT
        return sw


class GripperDrive(_Drive):
    """The fingers behind a CiA 402 drive in profile position mode; the model's gripper times them."""

    eds = co.GRIPPER_EDS

    def supported_modes(self) -> tuple[int, ...]:
        return (co.MODE_PROFILE_POSITION,)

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
