"""A simulated controller's ring of position records, turned into the arm's rows on its own clock:
the CANopen drives' interpolated position mode (CiA 402, 0x6060 = 7: firmware_sim.canopen) and the
serial controller's buffered stream (docs/mk2-protocol.md, "Buffered stream").

A record is one axis's position (counts) and the counter of the host's tick it belongs to (a SYNC
counter 1..240 on CAN: 0x60C1 sub 1 and 0x2004; a frame's tick mod 256 on the serial line).
Records lie on a grid of every `record_ticks`-th tick (0x60C2, the interpolation period); the
controller makes rows one tick apart from them (mk2spec.records: Catmull-Rom, exact on the paper's
quadratic pieces). A record replaces its axis's records from its tick on (a positioned write into
the ring, 0x60C4 sub 4), so a host sends only what is new, or the future again when it changes its
mind. Records are staged as they arrive and committed at the next tick, as synchronous RPDOs are,
so the axes' records of one burst take effect together. A record lost on the way, alone between two
that came, is bridged by the mean of its neighbours; more missing ends the rows there.

With the start's gate (the serial controller's `STREAM ... START`: `commit(..., gate=buffer)`),
the ring runs on the row buffer's own time, the clock less its slip (mk2spec.row_buffer): a record
is late, pruned or rewritten by that time. And a motion the controller missed the start of (the
host stalled before its moving records were up, the arm resting on the tail at rest it held) is not
refused as late: when the records that come go on from the grid tick after that tail and move, the
buffer's time slips back to the tail's first record, and the motion runs from there, late by the
stall (up to MAX_LATE_START_TICKS). Late records of the same rest that go on from that tail (the
hold after a stall over a motion's end, a lead's rows at rest) extend it and slip nothing, so the
motion's records after them still go on from the tail. A ring keeps its last two records for
that, however old.

The axes share one clock (mk2spec.tick_clock, locked to the host's ticks) and one row buffer
(mk2spec.row_buffer, in the model), as one multi-axis controller's do: the arm's rows advance on
that clock when the host stalls, and a buffer that runs dry brakes the arm along its rows
(UNDERRUN). Separate CAN drives would each need the arm's brake law to do the same (docs/can.md).
"""

from __future__ import annotations

import numpy as np

from mk2spec import canopen as co
from mk2spec.records import rows_from_records
from mk2spec.tick_clock import TickClock

PHASE_RESTAMP_S = 20e-6  # the buffer's rows follow the clock's phase once it has moved this far
MAX_LATE_START_TICKS = 80  # the furthest back a missed start may slip the buffer's time (0.4 s at 200 Hz)


class RecordRing:
    def __init__(
        self,
        axes: int,
        period_s: float,
        record_ticks: int,
        rad_per_count: np.ndarray,
        modulus: int = co.SYNC_COUNTER_MAX,
        offset: int = 1,
        behind: int = co.IP_BEHIND_TICKS,
    ):
        """`modulus`, `offset`: how the host's counter names a tick (a SYNC counter: 240, from 1);
        a record's tick is read within [now - behind, now - behind + modulus)."""
        if modulus % record_ticks:
            raise ValueError(f"record ring: {record_ticks} ticks a record does not divide the counter's {modulus}")
        self.axes, self.period_s, self.record_ticks = axes, period_s, record_ticks
        self.behind = behind
        self.rad_per_count = np.asarray(rad_per_count, dtype=float)
        self.clock = TickClock(period_s, modulus, offset=offset)
        self._records: list[dict[int, int]] = [{} for _ in range(axes)]
        self._staged: list[list[tuple[int, int]]] = [[] for _ in range(axes)]
        self._written_origin_s: float | None = None  # the clock's phase the rows held were written at
        self.enabled = [False] * axes  # 0x60C4 sub 6 per axis: 1 takes records, 0 clears and refuses them
        # A record's tick is read from its counter within [now - behind, now - behind + modulus): one
        # stamped further ahead reads as one far behind, and is refused as late.
        self.counters = {"records": 0, "records_late": 0, "records_off_grid": 0, "records_in_halt": 0}

    def clear(self, axis: int | None = None) -> None:
        for a in range(self.axes) if axis is None else (axis,):
            self._records[a].clear()
            self._staged[a].clear()

    def restart_clock(self) -> None:
        """The master's ticks start again (a cleared buffer: its set-up): the phase locks afresh on
        the next SYNC, the rows are stamped on it."""
        self.clock.reset()
        self._written_origin_s = None

    def stage(self, axis: int, counter: int, counts: int) -> None:
        """An RPDO's record (from the receive side): taken at the next SYNC."""
        if self.enabled[axis]:
            self._staged[axis].append((counter, counts))

    def halt_time(self, counter: int, now_s: float) -> float:
        """The host's halt (CiA 402 controlword bit 8; the buffered stream's H frame): the stamp of
        the row of the tick `counter` names, where the brake begins (mk2spec.row_buffer)."""
        return self.clock.time_of(self._tick(counter, now_s))

    def drop_staged(self) -> int:
        """Records that came while a halt's brake ran (or its bit is held): never used. How many
        (the arm's: the most any axis had staged)."""
        dropped = max((len(staged) for staged in self._staged), default=0)
        for staged in self._staged:
            staged.clear()
        self.counters["records_in_halt"] += dropped
        return dropped

    def rest_at(self, now_s: float, counts) -> None:
        """A halt came to rest at `counts` (per axis) by buffer time `now_s`: the records beyond
        were never run, so the rings end in a tail at rest there (the last two grid records equal),
        and the host's next records go on from the arm as it stands."""
        r = self.record_ticks
        g = int(np.floor(self.clock.tick_at(now_s) + 1e-9)) // r * r
        for axis, ring in enumerate(self._records):
            ring.clear()
            ring[g - r] = ring[g] = int(counts[axis])

    def through_halt(self, model, now_s: float, held: bool = False) -> bool:
        """The host's halt on `model` (mk2spec.model), at a tick: once it has come to rest the rings
        end where the arm stopped (rest_at); while it brakes, or while `held` (CAN's bit stays
        set), the records staged are dropped. True: the tick commits its records as usual."""
        if model.buffer.take_halt_end():  # at rest on the path: the records beyond were never run
            self.rest_at(now_s, np.rint(model.buffer.rows[0, : model.profile.dof] / model.rad_per_count))
        if held or model.halting:
            self.drop_staged()
            return False
        return True

    def _tick(self, counter: int, now_s: float) -> int:
        return self.clock.unwrap(counter, now_s, behind=self.behind)

    def _late_start(self, gate, now_s: float) -> float:
        """The slip (s) that makes a missed start's records current: every axis's ring ends in a
        tail at rest where the arm rests (its last two records equal), and the records staged go
        on from the grid tick after it, behind the buffer's time. 0: not such a start."""
        rest, r = gate.resting_at(now_s), self.record_ticks
        if rest is None or not all(self._staged):
            return 0.0
        ends = {max(ring) if ring else None for ring in self._records}
        end = ends.pop() if len(ends) == 1 else None
        now = int(np.floor(self.clock.tick_at(now_s - gate.slip_s) + 1e-9))
        if end is None or not now - MAX_LATE_START_TICKS <= end + r < now - 2 * r:
            return 0.0
        t_end = self.clock.time_of(end)
        moves = False
        for axis, staged in enumerate(self._staged):
            ring, rpc = self._records[axis], self.rad_per_count[axis]
            if ring.get(end - r) != ring[end] or abs(ring[end] * rpc - rest[axis]) > 0.5 * rpc:
                return 0.0
            if min(self.clock.unwrap(c, t_end, behind=0) for c, _ in staged) != end + r:
                return 0.0
            moves = moves or any(counts != ring[end] for _, counts in staged)
        # Late records of the same rest (the host's hold after a stall over a motion's end, a
        # lead's rows at rest) change nothing: they extend the tail (commit), never slip it. Only a
        # motion is worth running late.
        return (now - (end - r)) * self.period_s if moves else 0.0

    def _rest_after_tail(self, ring: dict[int, int], counter: int, counts: int) -> int | None:
        """The grid tick after a tail at rest (its last two records equal), when `counter` names it
        and holds the same rest: the host's hold, or a lead's rows at rest, sent before a stall's
        end; else None."""
        if len(ring) < 2:
            return None
        end = max(ring)
        if ring.get(end - self.record_ticks) != ring[end] or counts != ring[end]:
            return None
        tick = self.clock.unwrap(counter, self.clock.time_of(end), behind=0)
        return tick if tick == end + self.record_ticks else None

    def commit(self, now_s: float, write_rows, gate=None) -> None:
        """At a SYNC: the staged records into the axes' rings, the rows they change to
        `write_rows(first_stamp_s, step_s, rows)` on the drive's clock. `gate`: the row buffer
        whose start's gate slips its time behind the clock (the ring then runs on that time)."""
        if not self.clock.locked:
            return
        if gate is not None:
            if late := self._late_start(gate, now_s):
                gate.slip_back(late)
            now_s -= gate.slip_s
        now = int(np.floor(self.clock.tick_at(now_s)))
        r = self.record_ticks
        changed = None
        for axis, staged in enumerate(self._staged):
            ring = self._records[axis]
            for counter, counts in staged:
                tick = self._tick(counter, now_s)
                late = tick < now - 2 * r or (ring and tick > max(ring) + r)  # behind, or read as far ahead
                rest = self._rest_after_tail(ring, counter, counts) if gate is not None and late else None
                if rest is not None:  # the same rest, late: the tail goes on (a missed start may follow)
                    ring[rest] = counts
                    self.counters["records"] += 1
                elif tick % r:
                    self.counters["records_off_grid"] += 1
                elif tick < now - 2 * r:  # behind the segment the drive runs in: too late to use
                    self.counters["records_late"] += 1
                else:
                    if ring and tick <= max(ring):  # a positioned write: the axis's future from here on
                        for k in [k for k in ring if k >= tick]:
                            del ring[k]
                    ring[tick] = counts
                    self.counters["records"] += 1
                    changed = tick if changed is None else min(changed, tick)
            staged.clear()
            last_two = sorted(ring)[-2:]  # kept: the tail a missed start goes on from
            for k in [k for k in ring if k < now - 4 * r and k not in last_two]:
                del ring[k]
        if changed is None:
            return
        # A record moves the Catmull-Rom segments up to two records before it. The rows are stamped
        # on the clock's phase as it was when they were first written, so each write lands on the
        # rows held; a phase that has moved further (an earlier SYNC, the creep) moves every row:
        # then all of them from now on, on the new phase.
        held = (now // r) * r
        first = max(min(ring) for ring in self._records) if all(self._records) else changed
        origin = self._written_origin_s
        moved = origin is None or abs(self.clock.origin_s - origin) > PHASE_RESTAMP_S
        if moved:
            origin = self._written_origin_s = self.clock.origin_s
        start = max(held if moved else changed - 2 * r, held, first)
        rows, before = self._arm_records(start)
        if rows is not None:
            q = rows * self.rad_per_count
            prev = None if before is None else before * self.rad_per_count
            rows = rows_from_records(q, r * self.period_s, r, prev)
            write_rows(origin + start * self.period_s, self.period_s, rows)

    def _arm_records(self, start: int):
        """The arm's records on the grid from `start` to where every axis has one (a single hole
        bridged), and the record before `start` where every axis has it."""
        r = self.record_ticks
        columns = []
        for ring in self._records:
            if not ring:
                return None, None
            last, col, k = max(ring), [], start
            while k <= last:
                if k in ring:
                    col.append(ring[k])
                elif k - r in ring and k + r in ring:
                    col.append((ring[k - r] + ring[k + r]) / 2.0)
                else:
                    break
                k += r
            columns.append(col)
        n = min(len(col) for col in columns)
        if n == 0:
            return None, None
        rows = np.array([col[:n] for col in columns], dtype=float).T
        before = [ring.get(start - r) for ring in self._records]
        return rows, None if any(b is None for b in before) else np.array(before, dtype=float)

    def fill_records(self, now_s: float) -> int:
        """Records held beyond now, the fewest of any axis (0x60C4 sub 2, 0x2003)."""
        if not self.clock.locked or not all(self._records):
            return 0
        ahead = min(max(ring) for ring in self._records) - self.clock.tick_at(now_s)
        return max(0, int(ahead // self.record_ticks))
