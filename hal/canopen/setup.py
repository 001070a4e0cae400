"""The CANopen set-up of one node (hal.canopen.driver runs it at configure and at every recover):
its heartbeat awaited, its device type checked, its objects written by SDO, interpolated position
mode's buffer configured where it runs, its PDOs mapped and read back, canopen's CiA 402 state
machine walked to Operation enabled (a fault reset first where it is in FAULT). docs/can.md,
"Set-up", is the prose.
"""

from __future__ import annotations

import time

import numpy as np
from canopen.profiles.p402 import BaseNode402

from hal.base import HardwareError
from hal.canopen.settings import CanopenSettings
from mk2spec import canopen as co

# The controlword that keeps a node in the state it is in (a FAULT's reset needs a rising edge later).
_HOLDING_CONTROLWORD = {
    "FAULT": co.CW_DISABLE_VOLTAGE,
    "OPERATION ENABLED": co.CW_ENABLE_OPERATION,
    "SWITCHED ON": co.CW_SWITCH_ON,
}


class NodeLink:
    """What the receive thread hears of one node, written there and read by the tick."""

    __slots__ = ("node", "label", "statusword", "position", "sync", "t", "heartbeat_t", "nmt_state", "decoders", "fill")

    def __init__(self, node: BaseNode402, label: str):
        self.node, self.label = node, label
        self.statusword = 0
        self.position = 0
        self.sync = -1  # the index of the SYNC this TPDO answered (the last one sent before it came)
        self.t = 0.0
        self.heartbeat_t = 0.0
        self.nmt_state = 0
        self.decoders = None  # ((byte offset, bytes, OD variable) of each object the TPDO maps)
        self.fill = 0  # interpolated position: records the drive's buffer holds beyond now (0x2003)


class NodeSetup:
    def __init__(self, settings: CanopenSettings, profile):
        self.s, self.profile = settings, profile
        self._state_machines: set[int] = set()  # nodes whose canopen 402 state machine is set up

    def await_heartbeats(self, nodes: list[NodeLink]) -> None:
        """Every node to pre-operational, then a heartbeat from each sent after that: one heard
        before may be a node's last (it fell silent since)."""
        asked = time.monotonic()
        for entry in nodes:
            entry.node.nmt.state = "PRE-OPERATIONAL"
        deadline = asked + self.s.boot_timeout_s
        while missing := [n for n in nodes if n.heartbeat_t <= asked]:
            if time.monotonic() > deadline:
                raise HardwareError(
                    f"canopen: {missing[0].label} does not answer on {self.s.interface} {self.s.channel} "
                    f"(no heartbeat within {self.s.boot_timeout_s:g} s)"
                )
            time.sleep(0.005)

    def choose_mode(self, axes: list[NodeLink]) -> tuple[bool, str]:
        """Interpolated position where every axis offers it (0x6502 bit 6) and `mode` allows, else
        cyclic synchronous position; and why."""
        offered = [ax.node.sdo[co.SUPPORTED_DRIVE_MODES].raw for ax in axes]
        lacking = [(ax, bits) for ax, bits in zip(axes, offered, strict=True) if not bits & co.SUPPORTS_IP]
        if self.s.mode == "ip" and lacking:
            ax, bits = lacking[0]
            raise HardwareError(
                f"canopen: {ax.label} offers no interpolated position mode (0x6502 = 0x{bits:08X}); "
                f'hal.canopen.mode = "ip" needs it (use "auto" to fall back to CSP)'
            )
        why = "every axis offers it" if not lacking else f"{lacking[0][0].label} lacks it"
        return self.s.mode != "csp" and not lacking, "asked" if self.s.mode != "auto" else why

    def set_up_node(self, entry: NodeLink, axis: int | None, ip_mode: bool) -> None:
        """One node (an axis, or the gripper where `axis` is None) configured and operational."""
        node, label = entry.node, entry.label
        device_type = node.sdo[co.DEVICE_TYPE].raw
        if device_type != co.DEVICE_TYPE_402_SERVO:
            raise HardwareError(
                f"canopen: {label} is device type 0x{device_type:08X}, not a CiA 402 servo drive "
                f"(0x{co.DEVICE_TYPE_402_SERVO:08X})"
            )
        sdo = node.sdo
        sdo[co.CYCLE_PERIOD_US].raw = round(1e6 / self.s.rate_hz)
        sdo[co.SYNC_COUNTER_OVERFLOW].raw = co.SYNC_COUNTER_MAX
        sdo[co.HEARTBEAT_PRODUCER_MS].raw = self.s.heartbeat_ms
        ip = ip_mode and axis is not None
        if axis is not None:
            sdo[co.SYNC_WATCHDOG_PERIODS].raw = self.s.sync_watchdog_periods
            p, rpc = self.profile, self.profile.rad_per_count
            sdo[co.SOFTWARE_POSITION_LIMIT][1].raw = int(np.ceil(p.position_min_rad[axis] / rpc[axis]))
            sdo[co.SOFTWARE_POSITION_LIMIT][2].raw = int(np.floor(p.position_max_rad[axis] / rpc[axis]))
            sdo[co.MODES_OF_OPERATION].raw = co.MODE_IP if ip else co.MODE_CSP
            if ip:
                self.set_up_ip(sdo)
        else:
            sdo[co.MODES_OF_OPERATION].raw = co.MODE_PROFILE_POSITION
        self.map_pdos(entry, ip)
        if node.id not in self._state_machines:
            node.setup_402_state_machine(read_pdos=False)
            node.tpdo[1].callbacks.remove(node.on_TPDOs_update_callback)  # the driver's on_tpdo keeps its cache
            self._state_machines.add(node.id)
        start, statusword = node.sdo[co.POSITION_ACTUAL].raw, node.sdo[co.STATUSWORD].raw
        node.tpdo_values[co.STATUSWORD] = statusword
        if not ip:
            node.rpdo[1][co.TARGET_POSITION].raw = start  # hold where it is when enabled
        node.rpdo[1][co.CONTROLWORD].raw = _HOLDING_CONTROLWORD.get(co.state_of(statusword), co.CW_SHUTDOWN)
        entry.position, entry.statusword = start, statusword
        node.nmt.state = "OPERATIONAL"

    def set_up_ip(self, sdo) -> None:
        """The interpolation buffer: Catmull-Rom records every ip_record_ticks SYNC periods, the ring
        organisation (records at their ticks' places), cleared, then taking records; a halt
        (controlword bit 8: the operator's stop) brakes along the buffer's path."""
        sdo[co.IP_SUBMODE].raw = co.IP_SUBMODE_CATMULL_ROM
        sdo[co.HALT_OPTION].raw = co.HALT_ON_PATH
        record_us = round(1e6 * self.s.ip_record_ticks / self.s.rate_hz)
        whole_ms = record_us % 1000 == 0 and record_us < 256_000
        value, index = (record_us // 1000, -3) if whole_ms else (record_us // 100, -4)
        if not 0 < value <= 255:
            raise HardwareError(f"canopen: an interpolation period of {record_us} us does not fit 0x60C2")
        sdo[co.IP_TIME_PERIOD][1].raw = value
        sdo[co.IP_TIME_PERIOD][2].raw = index
        sdo[co.IP_DATA_CONFIG][co.IP_CONFIG_ORGANISATION].raw = co.IP_ORGANISATION_RING
        sdo[co.IP_DATA_CONFIG][co.IP_CONFIG_CLEAR].raw = 0
        sdo[co.IP_DATA_CONFIG][co.IP_CONFIG_CLEAR].raw = 1

    @staticmethod
    def map_pdos(entry: NodeLink, ip: bool) -> None:
        """RPDO1 and TPDO1 rewritten, saved and read back: RPDO1 the controlword and CSP's target,
        or IP's record and its SYNC counter (each record a frame of its own, on the host's event);
        TPDO1 on every SYNC: statusword, position, the sample's SYNC counter (and IP's fill). The
        TPDO's decoders kept for the receive thread."""
        node, label = entry.node, entry.label
        sample = ((co.SAMPLE_SYNC_COUNTER, 0),) if co.SAMPLE_SYNC_COUNTER in node.object_dictionary else ()
        received = ((co.IP_DATA_RECORD, 1), (co.IP_RECORD_SYNC, 0)) if ip else ((co.TARGET_POSITION, 0),)
        sent = ((co.IP_FILL_RECORDS, 0),) if ip else ()
        for pdo, objects, trans_type in (
            (node.rpdo[1], ((co.CONTROLWORD, 0), *received), 255 if ip else 1),
            (node.tpdo[1], ((co.STATUSWORD, 0), (co.POSITION_ACTUAL, 0), *sample, *sent), 1),
        ):
            pdo.read()
            pdo.clear()
            for index, subindex in objects:
                pdo.add_variable(index, subindex)
            pdo.trans_type = trans_type  # 1: synchronous, every SYNC; 255: on the host's event
            pdo.enabled = True
            pdo.save()
            taken = pdo.map_array[0].raw
            if taken != len(objects):  # read back: a drive may refuse a mapping without an abort
                raise HardwareError(
                    f"canopen: {label} took {taken} of the {len(objects)} objects mapped to its {pdo.name}"
                )
        entry.decoders = tuple((var.offset // 8, var.length // 8, var.od) for var in node.tpdo[1].map)

    @staticmethod
    def reset_fault(entry: NodeLink, attempts: int = 5) -> None:
        """Fault reset: a rising edge of controlword bit 7, again while the drive refuses (its
        fault still present, the arm still settling), each answered by a fresh statusword."""
        node = entry.node
        for _ in range(attempts):
            node.controlword = co.CW_DISABLE_VOLTAGE
            node.check_statusword(timeout=0.2)
            node.controlword = co.CW_FAULT_RESET
            for _ in range(5):
                node.check_statusword(timeout=0.2)
                if co.state_of(entry.statusword) != "FAULT":
                    return
        code = node.sdo[co.ERROR_CODE].raw
        raise HardwareError(
            f"canopen: {entry.label} refused its fault reset {attempts} times (error code 0x{code:04X} "
            f"{co.emcy_name(code)})"
        )

    @staticmethod
    def enable(entry: NodeLink, target: str = "OPERATION ENABLED", attempts: int = 3) -> None:
        """canopen's CiA 402 state machine, step by step to `target` (a FAULT via its reset). Its
        wait for each step's statusword is 0.2 s: a drive slower than that once (a busy machine's
        simulated drives, a node that just booted) is asked again, from the state it reached."""
        for attempt in range(attempts):
            try:
                entry.node.state = target
                return
            except (RuntimeError, ValueError) as exc:  # canopen: RuntimeError, a timeout; ValueError, refused
                if isinstance(exc, ValueError) or attempt == attempts - 1:
                    state = co.state_of(entry.statusword)
                    raise HardwareError(
                        f"canopen: {entry.label} did not reach {target} ({exc}; it is {state})"
                    ) from None
