"""The `[hal.canopen]` settings, checked when pickd starts: every error names the key, the value
and the limit."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from mk2spec import canopen as co

BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
# The cycle must leave the bus time for the answers to come back within the period: the TPDOs of
# a SYNC are paired with it by arriving before the next one (hal.canopen.driver).
MAX_BUS_LOAD = 0.6
# Interpolated position: records (RPDOs, lower priority than SYNC and the TPDOs on a real bus) may
# fill the bus to this share of a period while a motion's future goes out.
MAX_RECORD_LOAD = 0.9
MODES = ("auto", "ip", "csp")


def cycle_bits(axes: int, gripper: bool) -> int:
    """One SYNC period's frames: an RPDO per node (6 bytes: controlword, target), a TPDO per axis
    (7 bytes: statusword, position, the SYNC counter it was sampled at) and the gripper's (6
    bytes), and the SYNC with its counter (1 byte)."""
    nodes = axes + (1 if gripper else 0)
    return (
        nodes * co.frame_bits(6) + axes * co.frame_bits(7) + (1 if gripper else 0) * co.frame_bits(6) + co.frame_bits(1)
    )


def ip_base_bits(axes: int, gripper: bool) -> int:
    """One SYNC period in interpolated position mode without records: the axes' TPDOs (8 bytes: the
    buffer's fill added), the gripper's RPDO and TPDO, the SYNC."""
    return axes * co.frame_bits(8) + (co.frame_bits(6) + co.frame_bits(6) if gripper else 0) + co.frame_bits(1)


@dataclass(frozen=True)
class CanopenSettings:
    interface: str = "socketcan"  # python-can's interface name: socketcan, slcan, virtual, ...
    channel: str = "can0"  # socketcan: the netdev; slcan: the serial device; virtual: any name
    bitrate: int = 1_000_000
    node_ids: tuple[int, ...] = co.AXIS_NODE_IDS
    gripper_node: int = co.GRIPPER_NODE_ID  # 0: no gripper on the bus
    rate_hz: float = 250.0  # SYNC rate: one SYNC per tick of the loop
    heartbeat_ms: int = 50  # written to every node's 0x1017
    heartbeat_timeout_s: float = 0.15  # the consumer time: no heartbeat for this long is a lost node
    reply_timeout_s: float = 0.1  # no TPDO from an axis for this long is a lost link
    sync_watchdog_periods: int = 12  # written to every drive's 0x2000
    sdo_timeout_s: float = 0.5
    boot_timeout_s: float = 2.0  # a node's heartbeat at start-up and after a reset
    reconnect_max_s: float = 4.0
    reader_priority: int = 49  # SCHED_FIFO of the receive thread when permitted; 0: normal
    tty_baudrate: int = 115200  # slcan: the adapter's serial speed
    open_delay_s: float = 0.0  # slcan: wait after opening the port (2.0 for adapters that reset on open)
    mode: str = "auto"  # auto: interpolated position where every axis offers it (0x6502), else CSP
    ip_record_ticks: int = 4  # interpolated position: a record every this many SYNC periods (0x60C2)
    # Interpolated position: the stall a motion's start rides through. A drive consumes its buffer
    # on its clock from the moment the host queues a motion, and a stall while the link is still
    # filling it would find it short: the start waits this long after the fill, at rest, so that
    # such a stall ends before the arm moves (docs/can.md, "The start's lead"). 0: the fill alone.
    start_span_s: float = 0.2

    @classmethod
    def from_settings(cls, settings: dict, dof: int) -> CanopenSettings:
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise ValueError(f"hal.canopen: unknown setting(s) {', '.join(unknown)} (known: {', '.join(known)})")
        values = dict(settings)
        if "node_ids" in values:
            ids = values["node_ids"]
            if not isinstance(ids, (list, tuple)) or not all(isinstance(i, int) for i in ids):
                raise ValueError(f"hal.canopen.node_ids: expected a list of {dof} node ids, got {ids!r}")
            values["node_ids"] = tuple(ids)
        for name, value in values.items():
            default = known[name].default
            if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
                values[name] = value = float(value)
            if type(value) is not type(default):
                raise ValueError(f"hal.canopen.{name}: expected {type(default).__name__}, got {value!r}")
        s = cls(**values)
        s.check(dof)
        return s

    def check(self, dof: int) -> None:
        import can

        if self.interface not in can.interfaces.VALID_INTERFACES:
            raise ValueError(
                f"hal.canopen.interface: unknown python-can interface {self.interface!r} "
                f"(e.g. socketcan, slcan, virtual)"
            )
        if self.bitrate not in BITRATES:
            raise ValueError(
                f"hal.canopen.bitrate: {self.bitrate} bit/s is not a CANopen bit rate ({', '.join(map(str, BITRATES))})"
            )
        if len(self.node_ids) != dof:
            raise ValueError(f"hal.canopen.node_ids: {len(self.node_ids)} ids for a {dof}-axis arm")
        ids = [*self.node_ids, *([self.gripper_node] if self.gripper_node else [])]
        for i in ids:
            if not 1 <= i <= 127:
                raise ValueError(f"hal.canopen: node id {i} is outside 1..127")
        if len(set(ids)) != len(ids):
            raise ValueError(f"hal.canopen: node ids {ids} are not distinct (axes and gripper)")
        for name in ("rate_hz", "heartbeat_timeout_s", "reply_timeout_s", "sdo_timeout_s", "boot_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"hal.canopen.{name}: expected a value > 0, got {getattr(self, name)!r}")
        if not 1 <= self.heartbeat_ms <= 65535:
            raise ValueError(f"hal.canopen.heartbeat_ms: expected 1..65535 ms, got {self.heartbeat_ms}")
        if self.heartbeat_timeout_s * 1000 <= self.heartbeat_ms:
            raise ValueError(
                f"hal.canopen.heartbeat_timeout_s: {self.heartbeat_timeout_s:g} s must exceed the heartbeat "
                f"period heartbeat_ms = {self.heartbeat_ms} ms"
            )
        if not 2 <= self.sync_watchdog_periods <= 255:
            raise ValueError(f"hal.canopen.sync_watchdog_periods: expected 2..255, got {self.sync_watchdog_periods}")
        if self.mode not in MODES:
            raise ValueError(f"hal.canopen.mode: {self.mode!r} is not one of {', '.join(MODES)}")
        if not 1 <= self.ip_record_ticks <= 12 or co.SYNC_COUNTER_MAX % self.ip_record_ticks:
            raise ValueError(
                f"hal.canopen.ip_record_ticks: expected 1..12 dividing the SYNC counter's 240, "
                f"got {self.ip_record_ticks}"
            )
        if not 0.0 <= self.start_span_s <= 0.5:
            raise ValueError(f"hal.canopen.start_span_s: expected 0 to 0.5 s, got {self.start_span_s:g}")
        load = self.bus_load()
        if load > MAX_BUS_LOAD:
            raise ValueError(
                f"hal.canopen.rate_hz: {self.rate_hz:g} Hz loads the {self.bitrate} bit/s bus {100 * load:.0f}% "
                f"(limit {100 * MAX_BUS_LOAD:.0f}%: {cycle_bits(len(self.node_ids), bool(self.gripper_node))} bits "
                f"per SYNC period)"
            )

    def start_ticks(self) -> int:
        """start_span_s in SYNC periods (hal.parts.SetpointSink.start_ticks)."""
        return math.ceil(self.start_span_s * self.rate_hz - 1e-9)

    def ip_records_per_tick(self) -> int:
        """Records per axis a tick may send (the nearest first) while the future goes out: what the
        bus carries in MAX_RECORD_LOAD of a period beside the cycle's own frames, at least one."""
        room = MAX_RECORD_LOAD * self.bitrate / self.rate_hz - ip_base_bits(len(self.node_ids), bool(self.gripper_node))
        return max(1, int(room // (len(self.node_ids) * co.frame_bits(7))))

    def bus_load(self) -> float:
        """The cyclic frames' share of the bus, worst-case stuffing (heartbeats add < 1%)."""
        return cycle_bits(len(self.node_ids), bool(self.gripper_node)) * self.rate_hz / self.bitrate
