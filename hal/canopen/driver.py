"""The CANopen master: the HAL backend "canopen" (python-can for the bus, the canopen package for
the object dictionaries, SDO, PDO mapping, NMT, EMCY and the CiA 402 state machine).

Set-up (configure, and again at every recover): each node to pre-operational and its heartbeat
awaited; its device type (0x1000) must be a CiA 402 servo drive; SDO writes of the cycle period
(0x1006), the SYNC counter's overflow (0x1019), the drive's SYNC watchdog (0x2000), the heartbeat
producer (0x1017), the software position limits from the robot profile (0x607D) and the mode
(0x6060: 8 for the axes, 1 for the gripper); the PDO mapping (RPDO1: controlword, target position;
TPDO1: statusword, position actual; both synchronous); NMT start; each target set to where the
axis is; then canopen's 402 state machine to Operation enabled (a fault reset first where a
drive is in FAULT). While set-up runs, a keeper thread sends the RPDOs and SYNC at the loop's
rate (the 402 state machine needs the cyclic exchange); the loop's first write takes over.

Every tick `write` sets each RPDO's target and sends the RPDOs, then the SYNC with its counter
(1..240, the loop's tick count, so a drive knows how many periods a gap was); `read` returns the
positions the TPDOs of the last SYNC brought. A receive thread (SCHED_FIFO when permitted) owns
the bus's input and hands each frame to canopen.

Faults: an EMCY from any node (HardwareError with the node, the joint and the code), a node's
heartbeat older than the consumer time, every node silent at once (bus-off, or the adapter
gone), no TPDO from an axis within `reply_timeout_s`, the bus's own error (the port vanishing):
the supervisor stops the motion and `_on_error` quick-stops every drive. After a link loss the
receive thread reopens the bus with back-off; the arm moves again only after `recover()`.
"""

from __future__ import annotations

import logging
import struct
import threading
import time

import can
import canopen
import numpy as np
from canopen.profiles.p402 import BaseNode402

from hal.base import Hardware, HardwareError, JointCommand, JointState
from hal.canopen.bus_link import BusLink
from hal.canopen.diagnosis import Diagnosis
from hal.canopen.gripper import CanopenGripper
from hal.canopen.halt import HaltStep
from hal.canopen.ip_feed import IpFeed
from hal.canopen.keeper import CycleKeeper
from hal.canopen.settings import CanopenSettings
from hal.canopen.setup import NodeLink, NodeSetup
from hal.canopen.sync_ledger import SyncLedger
from hal.link_events import LinkEvents
from hal.parts import SetpointSink
from hal.process_stalls import ProcessStalls
from mk2spec import canopen as co

SYNC_COUNTER_OVERFLOW = co.SYNC_COUNTER_MAX
# An interpolated position record as RPDO1 carries it: controlword, 0x60C1 sub 1, 0x2004.
_RECORD = struct.Struct("<HiB")
# A tick this much later than the one before is the host's own stall: the liveness checks count
# from the end of it (the receive thread stood still too, and must first read what came).
HOST_STALL_PERIODS = 5

# canopen's 402 helper warns, for every node, that the mode of operation is not in a PDO: it is set
# once by SDO at set-up on purpose (a CSP drive never changes mode while it runs).
logging.getLogger("canopen.profiles.p402").setLevel(logging.ERROR)
IN_POSITION_COUNTS = 1
IN_POSITION_VELOCITY_COUNTS_S = 200.0


class CanopenHardware(LinkEvents, Hardware):
    backend = "canopen"

    def __init__(self, profile, **settings):
        super().__init__(profile)
        self.s = CanopenSettings.from_settings(settings, profile.dof)
        self._setup = NodeSetup(self.s, profile)
        self._rpc = profile.rad_per_count
        self._init_link_events()
        self.reader_priority = self.s.reader_priority
        self._link = BusLink(self.s, self.counts, self._report, self._realtime)
        self.network: canopen.Network | None = None
        self.axes: list[NodeLink] = []
        self.gripper_node: NodeLink | None = None
        self._diagnosis = Diagnosis(self.counts, self._label)
        self._keeper = CycleKeeper(self.s.rate_hz, self._keeper_cycle)
        self._send_lock = threading.Lock()
        self._streaming = False
        self._sync_index = 0  # SYNCs sent since the stream began
        self._tick0_ns: int | None = None
        self._ledger = SyncLedger(profile.dof, kept=int(self.s.reply_timeout_s * self.s.rate_hz) + 8)
        self._prev: tuple[float, np.ndarray] | None = None
        self._velocity = np.zeros(profile.dof)
        self.end_effector = CanopenGripper(self) if self.s.gripper_node else None
        # Interpolated position mode (chosen at set-up from 0x6502 unless `mode` says): the drives
        # hold the future, up to what a record's SYNC counter can name ahead (mk2spec.canopen).
        r = self.s.ip_record_ticks
        self.ip_mode = False
        span_s = (co.IP_AHEAD_TICKS - 3 * r) / self.s.rate_hz
        self._records_per_tick = self.s.ip_records_per_tick()
        span_s = 0.0 if self.s.mode == "csp" else span_s
        self.setpoint_sink = SetpointSink(span_s, self._records_per_tick * r, start_ticks=self.s.start_ticks())
        self._ip = IpFeed(r, int(round(1e9 / self.s.rate_hz)), profile.dof, self._records_per_tick, self._rpc)
        self._stalls = ProcessStalls(HOST_STALL_PERIODS / self.s.rate_hz)  # liveness counts from its end

    def _label(self, node_id: int) -> str:
        if node_id in self.s.node_ids:
            return f"node {node_id} (joint {self.s.node_ids.index(node_id) + 1})"
        return f"node {node_id} (gripper)" if node_id == self.s.gripper_node else f"node {node_id}"

    def _send_cycle(self, counter: int | None, stopped: threading.Event | None = None) -> None:
        """The RPDOs, then the SYNC: the drives take the targets at this SYNC. `stopped`: the
        keeper's flag; its cycle is not sent once the loop has taken over."""
        with self._send_lock, self._link.batch():
            if stopped is not None and stopped.is_set():
                return
            for ax in self.axes:
                ax.node.rpdo[1].transmit()
            if self.gripper_node is not None:
                self.gripper_node.node.rpdo[1].transmit()
            self.network.sync.transmit(counter)

    def _keeper_cycle(self, stopped: threading.Event) -> None:
        self._sync_index += 1
        self._send_cycle(None, stopped)

    # --- set-up -------------------------------------------------------------------------------------
    def _on_tpdo(self, entry: NodeLink, axis: int | None):
        def on_tpdo(pdo) -> None:
            # Each TPDO decoded once, by the object dictionary's own types; canopen's 402 cache
            # (tpdo_values, which its state machine reads) is kept here instead of by its callback.
            (o1, n1, sw_od), (o2, n2, pos_od), *sample = entry.decoders
            if len(sample) > 1:
                o4, n4, fill_od = sample.pop()
                entry.fill = fill_od.decode_raw(pdo.data[o4 : o4 + n4])
            data = pdo.data
            entry.statusword = sw = sw_od.decode_raw(data[o1 : o1 + n1])
            entry.position = pos_od.decode_raw(data[o2 : o2 + n2])
            entry.node.tpdo_values[co.STATUSWORD] = sw
            # The SYNC it answers: the one whose counter the drive sampled at (0x2002), else the
            # last one sent before it came (a TPDO late by a period is then paired one off).
            index = None
            if sample:
                ((o3, n3, c_od),) = sample
                index = self._ledger.index_of(c_od.decode_raw(data[o3 : o3 + n3]))
            entry.sync = self._sync_index if index is None else index
            if axis is not None and index is not None:
                self._ledger.sampled(index, axis, entry.position)
            entry.t = time.monotonic()
            self.counts["tpdos"] += 1

        return on_tpdo

    def _on_heartbeat(self, entry: NodeLink):
        def on_heartbeat(can_id: int, data: bytes, timestamp: float) -> None:
            entry.heartbeat_t = time.monotonic()
            entry.nmt_state = data[0] & 0x7F if data else 0

        return on_heartbeat

    def _on_emcy(self, node_id: int):
        def on_emcy(err) -> None:
            if err.code & 0xFF00 == 0:
                return  # error reset / no error
            self.counts["emcy"] += 1
            self._diagnosis.emcy_received(node_id, err.code)
            self._report("emcy", node=node_id, code=f"0x{err.code:04X}", error=co.emcy_name(err.code))

        return on_emcy

    def _build_network(self) -> None:
        self.network = self._link.open_network()
        self.axes = []
        for axis, node_id in enumerate(self.s.node_ids):
            self.axes.append(self._add_node(node_id, co.AXIS_EDS, axis))
        self.gripper_node = self._add_node(self.s.gripper_node, co.GRIPPER_EDS) if self.s.gripper_node else None

    def _add_node(self, node_id: int, eds: str, axis: int | None = None) -> NodeLink:
        node = BaseNode402(node_id, co.eds_path(eds))
        node.sdo.RESPONSE_TIMEOUT = self.s.sdo_timeout_s
        self.network.add_node(node)
        entry = NodeLink(node, self._label(node_id))
        node.tpdo[1].add_callback(self._on_tpdo(entry, axis))
        self.network.subscribe(0x700 + node_id, self._on_heartbeat(entry))
        node.emcy.add_callback(self._on_emcy(node_id))
        return entry

    def _set_up(self) -> None:
        """The whole set-up (module docstring): every node, then the state machines, then hold."""
        self._keeper.stop()
        self._diagnosis.clear()
        nodes = self._nodes()
        self._setup.await_heartbeats(nodes)
        try:
            self.ip_mode, why = self._setup.choose_mode(self.axes)
        except canopen.SdoCommunicationError as exc:
            raise HardwareError(f"canopen: reading 0x6502: SDO: {exc}") from None
        self._report("canopen_mode", level="info", mode="ip" if self.ip_mode else "csp", reason=why)
        if not self.ip_mode:
            self.setpoint_sink = SetpointSink()  # a CSP drive follows the target alone
        for axis, entry in enumerate(nodes):
            try:
                self._setup.set_up_node(entry, axis if axis < len(self.axes) else None, self.ip_mode)
            except canopen.SdoCommunicationError as exc:
                raise HardwareError(f"canopen: {entry.label}: SDO: {exc}") from None
            except canopen.SdoAbortedError as exc:
                raise HardwareError(f"canopen: {entry.label}: SDO refused: {exc}") from None
        if self.gripper_node is not None:
            self.end_effector.reset_targets()
        self._keeper.start()
        for entry in nodes:  # every fault reset first: an axis is enabled only once none is in FAULT
            if co.state_of(entry.statusword) == "FAULT":
                self._setup.reset_fault(entry)
        for entry in nodes:
            self._setup.enable(entry)
        self._diagnosis.clear()  # what the nodes said while being reset is not a fault of this run
        self._ledger.restart(self._sync_index, np.array([ax.position for ax in self.axes], dtype=np.int64))
        self._prev = None
        self._velocity = np.zeros(self.profile.dof)
        now = time.monotonic()
        for ax in self.axes:
            ax.t = max(ax.t, now)
        self._tick0_ns = None
        self._ip.forget()  # the drives' buffers were cleared (0x60C4 sub 6)
        self._streaming = True

    # --- lifecycle hooks ----------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self._build_network()
        self._link.start_receiving()

    def _on_activate(self) -> None:
        self._set_up()

    def _on_deactivate(self) -> None:
        self._keeper.stop()
        if self._streaming and not self._link.error:
            for ax in self.axes:
                ax.node.rpdo[1][co.CONTROLWORD].raw = co.CW_SHUTDOWN  # power off, holding on the brake
            try:
                self._send_cycle(None)
            except (can.CanError, OSError):
                pass
        self._streaming = False

    def _on_write(self, cmd: JointCommand) -> None:
        if self._link.error:
            raise HardwareError(f"canopen: {self._link.error}")
        if self._keeper.running:
            with self._send_lock:
                self._keeper.stop()
        counts = np.rint(cmd.position_rad / self._rpc).astype(np.int64)
        if self._tick0_ns is None:
            self._tick0_ns = cmd.stamp_ns
        ticks = round((cmd.stamp_ns - self._tick0_ns) * self.s.rate_hz * 1e-9)
        if not self.ip_mode:
            for ax, c in zip(self.axes, counts.tolist(), strict=True):
                ax.node.rpdo[1][co.TARGET_POSITION].raw = c
                ax.node.rpdo[1][co.CONTROLWORD].raw = co.CW_ENABLE_OPERATION
        if self.end_effector is not None:
            self.end_effector.before_sync()
        # Counted before it goes out: a TPDO answering this SYNC may come back before send returns.
        self._sync_index += 1
        counter = ticks % SYNC_COUNTER_OVERFLOW + 1
        self._ledger.sent(self._sync_index, counter, counts, cmd.stamp_ns, cmd.velocity_rad_s, cmd.acceleration_rad_s2)
        try:
            if self.ip_mode:
                self._send_records(cmd, counter)
            else:
                self._send_cycle(counter)
        except (can.CanError, OSError, RuntimeError) as exc:
            self._link.lost(f"send failed: {exc}")  # the adapter gone: the write may notice before the reader
            raise HardwareError(f"canopen: {self._link.error}") from None
        self.counts["syncs"] += 1

    def _send_records(self, cmd: JointCommand, counter: int) -> None:
        """Interpolated position: the tick's records, or the halt while the host stops the motion
        (hal.canopen.ip_feed), then the gripper's RPDO and the SYNC."""
        frames = self._ip.frames(cmd, counter, self.axes, self._tick0_ns, self.counts)
        if self._ip.step is HaltStep.BEGIN:
            self._report("halt", level="info", counter=counter)
        with self._send_lock, self._link.batch():
            for ax, cw, n, c in frames:
                self.network.send_message(ax.node.rpdo[1].cob_id, _RECORD.pack(cw, n, c))
            if self.gripper_node is not None:
                self.gripper_node.node.rpdo[1].transmit()
            self.network.sync.transmit(counter)

    def _on_read(self, now_ns: int) -> JointState:
        if self._link.error:
            raise HardwareError(f"canopen: {self._link.error}")
        now = time.monotonic()
        if self._stalls.read(now):  # this process stood still: what the nodes sent is still to be read
            self.counts["host_stalls"] += 1
        if self._streaming:
            if self._diagnosis.has_cause:
                self._diagnose([])  # a node's own EMCY names the fault before any silence it causes
            self._check_alive(now)
        axes = self.axes
        # One SYNC's sample of every axis (read mid-burst, some axes' TPDOs are of the newest SYNC
        # and others of the one before), at that SYNC's tick: the drives sample at the SYNC, and
        # its 0x2002 counter names it. Without one (the first SYNCs), the newest of each axis.
        index = self._ledger.complete_sample(max(ax.sync for ax in axes))
        if index is not None:
            counts = self._ledger.counts_at(index)
        else:
            counts = np.array([ax.position for ax in axes], dtype=np.int64)
        stamp_ns = self._ledger.stamp_ns(index) if index is not None else None
        t = stamp_ns * 1e-9 if stamp_ns is not None else max(ax.t for ax in axes)
        q = counts * self._rpc
        if self._prev is not None and t > self._prev[0]:
            self._velocity = (q - self._prev[1]) / (t - self._prev[0])
        if self._prev is None or t > self._prev[0]:
            self._prev = (t, q)
        if self._streaming and (self._diagnosis.emcy or not all(ax.statusword & 0x6F == 0x27 for ax in axes)):
            self._diagnose([ax for ax in axes if ax.statusword & 0x6F != 0x27])  # 0x27: OPERATION ENABLED
        # Against what the drives followed at the SYNC the sample answers; without one, each axis
        # against what it followed at the SYNC its own TPDO answered.
        if index is not None:
            ref = self._reference(index)
        else:
            refs = {ax.sync: self._reference(ax.sync) for ax in axes}
            ref = None
            if all(r is not None for r in refs.values()):
                ref = np.array([refs[ax.sync][j] for j, ax in enumerate(axes)])
        last = self._ledger.target(self._sync_index)
        last = counts if last is None else last
        speed = float(np.max(np.abs(self._velocity) / self._rpc))
        in_position = (
            speed <= IN_POSITION_VELOCITY_COUNTS_S and int(np.max(np.abs(last - counts))) <= IN_POSITION_COUNTS
        )
        return JointState(
            now_ns,
            t,
            q,
            self._velocity.copy(),
            counts,
            in_position,
            speed > IN_POSITION_VELOCITY_COUNTS_S,
            (),
            ref,
        )

    def _reference(self, index: int) -> np.ndarray | None:
        """What the drives followed at SYNC `index` (SyncLedger.reference)."""
        return self._ledger.reference(index, self.ip_mode, 1.0 / self.s.rate_hz, self._rpc)

    def _nodes(self) -> list[NodeLink]:
        return [*self.axes, *([self.gripper_node] if self.gripper_node else [])]

    def _diagnose(self, not_enabled: list[NodeLink]) -> None:
        """A HardwareError naming why the drives stopped, once a cause is known (Diagnosis)."""
        self._diagnosis.diagnose(not_enabled, self._nodes(), self._sync_index)

    def _check_alive(self, now: float) -> None:
        """Heartbeats, TPDOs and the bus itself alive, counted from the host's last stall (Diagnosis)."""
        s = self.s
        self._diagnosis.check_alive(
            now, self.axes, self._nodes(), self._stalls.since, s.reply_timeout_s, s.heartbeat_timeout_s
        )

    def _on_error(self, reason: str) -> None:
        """Quick-stop every drive: the keeper sends the quick-stop controlword with the SYNC from
        now on, so the positions keep coming while the arm stops (the record shows it). A lost
        link sends nothing: the drives' own SYNC watchdog stops them."""
        self._streaming = False
        self._diagnosis.clear()
        if self.network is not None and not self._link.error:
            for ax in self.axes:
                ax.node.rpdo[1][co.CONTROLWORD].raw = co.CW_QUICK_STOP
            self._keeper.start()

    def _on_recover(self) -> bool:
        if not self._link.wait_reopened(10.0):
            return False
        self._link.error = None
        try:
            self._set_up()
        except HardwareError as exc:
            self.error_reason = str(exc)
            self._report("recover_failed", error=str(exc))
            return False
        return True

    def _on_shutdown(self) -> None:
        self._keeper.stop()
        self._link.stop()

    def stats(self) -> dict[str, int | float | str]:
        out = {**self.counts, "bus_load": round(self.s.bus_load(), 3), "drive_mode": "ip" if self.ip_mode else "csp"}
        if self.ip_mode and self.axes:
            out["buffer_fill_s"] = round(min(ax.fill for ax in self.axes) * self.s.ip_record_ticks / self.s.rate_hz, 3)
        return out
