"""Why the drives stopped, named: a node's EMCY, a drive in FAULT, a node that fell silent, a lost
heartbeat, an axis whose TPDOs stopped, or the whole bus silent. Each is a HardwareError whose
text names the node, its joint and the cause; the master raises it from the tick's read."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from hal.base import HardwareError
from hal.canopen.setup import NodeLink
from mk2spec import canopen as co

STOP_CAUSE_SYNCS = 3  # SYNCs answered after a stop without a cause before "no node named a cause"


class Diagnosis:
    def __init__(self, counts: dict, label: Callable[[int], str]) -> None:
        self.counts = counts  # the HAL's counters (stats)
        self._label = label  # node id -> "node 2 (joint 2)"
        self.emcy: list[tuple[int, int]] = []  # (node id, code) not yet reported
        self._stopped_at_sync: int | None = None  # a 0xFF00 seen, its cause not yet

    def clear(self) -> None:
        """What the nodes said so far is not a fault of this run (a set-up, a stop handled)."""
        self.emcy.clear()
        self._stopped_at_sync = None

    def emcy_received(self, node_id: int, code: int) -> None:
        self.emcy.append((node_id, code))

    @property
    def has_cause(self) -> bool:
        """A node's own EMCY (not only "stopped because another did") waits to be reported."""
        return any(code != co.EMCY_STOPPED_BY_ARM for _, code in self.emcy)

    def diagnose(self, not_enabled: Sequence[NodeLink], nodes: Sequence[NodeLink], sync_index: int) -> None:
        """A drive left Operation enabled, or a node sent an EMCY: a HardwareError naming the
        cause. A drive's own EMCY or FAULT names it. The drives that stopped only because another
        did (QUICK STOP ACTIVE, EMCY 0xFF00) do not: then the cause is sought for up to
        STOP_CAUSE_SYNCS more SYNCs answered, a node whose TPDOs stopped coming (it fell silent)
        being the usual one (a bus that answers nothing at all is check_alive's)."""
        causes = [e for e in self.emcy if e[1] != co.EMCY_STOPPED_BY_ARM]
        if causes:
            node_id, code = causes[0]
            self.emcy.clear()
            raise HardwareError(f"canopen: EMCY from {self._label(node_id)}: 0x{code:04X} {co.emcy_name(code)}")
        faulted = [ax for ax in not_enabled if co.state_of(ax.statusword) == "FAULT"]
        # Silent against the freshest answer, not the host's SYNC counter: every TPDO comes a
        # transport's latency after its SYNC (an adapter's process descheduled on a busy host delays
        # them all alike), so a node is silent only when another answered 3 SYNCs it did not; the
        # longest silent is named.
        freshest = max(n.sync for n in nodes)
        silent = sorted((n for n in nodes if n.sync < freshest - 2), key=lambda n: n.sync)
        if self._stopped_at_sync is None:
            self._stopped_at_sync = freshest
        if not (faulted or silent or freshest - self._stopped_at_sync >= STOP_CAUSE_SYNCS):
            return
        self.clear()
        if faulted:
            raise HardwareError(f"canopen: {faulted[0].label} is in FAULT")
        stopped = sorted({co.state_of(ax.statusword) for ax in not_enabled}) or ["EMCY 0xFF00"]
        others = f"the others stopped the arm ({', '.join(stopped)})"
        if silent:
            n = silent[0]
            raise HardwareError(f"canopen: {n.label} fell silent (no TPDO for {sync_index - n.sync} SYNCs); {others}")
        raise HardwareError(f"canopen: the drives stopped the arm ({', '.join(stopped)}); no node named a cause")

    def check_alive(
        self,
        now: float,
        axes: Sequence[NodeLink],
        nodes: Sequence[NodeLink],
        since: float,
        reply_timeout_s: float,
        heartbeat_timeout_s: float,
    ) -> None:
        """A node's heartbeat older than the consumer time, or an axis's TPDOs older than the
        reply timeout, each counted from `since` at the earliest (the end of the host's last
        stall); when no axis has answered for the reply time either, or none answered a SYNC more
        than one after the stale axis's last, the bus itself is silent (bus-off, the adapter
        gone), not one node."""
        lost = [n for n in nodes if now - max(n.heartbeat_t, since) > heartbeat_timeout_s]
        stale = [ax for ax in axes if now - max(ax.t, since) > reply_timeout_s]
        if not (lost or stale):
            return
        # Staleness is judged by the clock, not by the SYNC counter: every TPDO comes a transport's
        # latency after its SYNC, and beside four hogs that lag passed 3 SYNCs (docs/reliability.md).
        # One node or the bus, by the SYNCs answered: a node silent alone leaves the others
        # answering the SYNCs after its last; a bus-off silences all within one SYNC, whose TPDOs
        # came over a few ms (read in bursts on a loaded host), so the first axis past the timeout
        # is not yet "every node silent" by the clock.
        together = bool(stale) and max(ax.sync for ax in axes) - min(ax.sync for ax in stale) <= 1
        if together or now - max(max(ax.t, since) for ax in axes) > reply_timeout_s:
            self.counts["bus_silent"] += 1
            raise HardwareError(
                f"canopen: bus silent: no frame from any node for {now - max(ax.t for ax in axes):.3f} s "
                f"(bus off, or the adapter unplugged)"
            )
        if lost:
            n = lost[0]
            self.counts["heartbeats_lost"] += 1
            raise HardwareError(
                f"canopen: heartbeat of {n.label} lost: none for {now - n.heartbeat_t:.3f} s "
                f"(consumer time {heartbeat_timeout_s:g} s)"
            )
        self.counts["timeouts"] += 1
        ax = stale[0]
        raise HardwareError(f"canopen: no TPDO from {ax.label} for {now - ax.t:.3f} s (timeout {reply_timeout_s:g} s)")
