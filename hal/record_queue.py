"""The host's side of a drive's interpolated position buffer that takes position records on a grid
of ticks (CiA 402 IP mode: hal.canopen; the drive's side: firmware_sim.record_ring).

Each tick's command is a window of rows one tick apart (hal.base.JointCommand); `RowFeed` says from
which tick the drive's rows must be replaced and with what. A record is the joints' positions at a
tick of the grid (every `record_ticks`-th tick, the drive's interpolation period): the rows that
fall on the grid become records, and a record replaces the drive's records from its tick on.
Records wait here until the link has room for them (`take`: the nearest first), so a motion's
start or a change of mind reaches the drive over a few ticks, the nearest part first, without a
burst the bus cannot carry. A replacement of a future the drive holds (a change of mind, a stop)
goes in one tick, whatever its length: the drive drops its future from a replacing record on, and
one record alone would leave it a moving tail close ahead. Records the drive holds already (a hold
repeated every tick, a window that only slid on) are not sent again.

At rest, the grid extends to the rows' ends: a whole window whose first row is at rest (a hold, a
motion starting from rest) puts that row on the grid tick at or before it where the drive holds
nothing there yet (where it does, that record is the motion's own, moving: a hold at a motion's
end keeps it), and a window whose last
row is at rest puts that row on the two grid ticks after it, so the drive's records end where the
arm stands still, the last two equal: a tail at rest, which its buffer holds (a motion's end falls
between records; the difference of the last two is the tail's velocity). A change of mind while moving keeps the
drive's record before it: the drive blends into the new rows over one interpolation period.
"""

from __future__ import annotations

import numpy as np

from hal.row_feed import RowUpdate

REST_RAD_S = 1e-12


class RecordQueue:
    def __init__(self, record_ticks: int, step_ns: int, dof: int):
        self.record_ticks, self.step_ns, self.dof = record_ticks, step_ns, dof
        self._ticks: list[int] = []
        self._rows: list[np.ndarray] = []  # positions (rad), one per tick in _ticks
        self._known: dict[int, np.ndarray] = {}  # what the drive holds once the queue is out
        self._whole_until = -(1 << 62)  # records up to this tick replace a future the drive holds

    def clear(self) -> None:
        """The drive's buffer was cleared: nothing is known to be there."""
        self._ticks.clear()
        self._rows.clear()
        self._known.clear()
        self._whole_until = -(1 << 62)

    def __len__(self) -> int:
        return len(self._ticks)

    def put(self, update: RowUpdate, tick0_ns: int, whole: bool) -> None:
        """The rows of `update` (stamped on the tick grid from `tick0_ns`), as records; `whole`:
        the update is the tick's whole window (it begins at the tick's own stamp)."""
        rows = update.rows
        if not len(rows):
            return
        r, d = self.record_ticks, self.dof
        first = round((update.first_stamp_ns - tick0_ns) / self.step_ns)
        n = len(rows)
        start = -(-first // r) * r  # the first grid tick at or after the first row
        ticks = list(range(start, first + n, r))
        positions = [rows[t - first, :d] for t in ticks]
        at_rest = np.all(np.abs(rows[0, d : 2 * d]) < REST_RAD_S)
        if whole and start != first and at_rest and start - r not in self._known:
            ticks.insert(0, start - r)
            positions.insert(0, rows[0, :d])
        if np.all(np.abs(rows[-1, d : 2 * d]) < REST_RAD_S):
            # The tail at rest: its position on the next two grid ticks, so the drive's last two
            # records are equal and its last row at rest (its tangent is their difference).
            for _ in range(2):
                ticks.append(ticks[-1] + r if ticks else start)
                positions.append(rows[-1, :d])
        if ticks:
            self._replace(ticks, positions, first)

    def _replace(self, ticks: list[int], positions: list[np.ndarray], now: int) -> None:
        """Queue the records from the first that the drive does not hold already; where the
        drive holds more beyond the window's end, the window's last record cuts it there."""
        known = self._known
        skip = 0
        while skip < len(ticks) and ticks[skip] in known and np.array_equal(known[ticks[skip]], positions[skip]):
            skip += 1
        if skip == len(ticks):
            if max(known) <= ticks[-1]:
                return  # nothing new (a hold, a window that only slid)
            skip -= 1
        ticks, positions = ticks[skip:], positions[skip:]
        if known and ticks[0] <= max(known):
            # A positioned write: the drive drops its future from ticks[0] when the record is
            # committed, so the records up to that future's end go in one tick (take), never a
            # first one alone ahead of a moving tail.
            self._whole_until = max(self._whole_until, min(max(known), ticks[-1]))
        for k in [k for k in known if k >= ticks[0] or k < now - 8 * self.record_ticks]:
            del known[k]
        known.update(zip(ticks, positions, strict=True))
        keep = 0
        while keep < len(self._ticks) and self._ticks[keep] < ticks[0]:
            keep += 1
        self._ticks[keep:] = ticks
        self._rows[keep:] = positions

    def take(self, most: int) -> list[tuple[int, np.ndarray]]:
        """Up to `most` records, the nearest first: (tick, positions rad); a replacement of what
        the drive holds whole, however many records that is."""
        whole = 0
        while whole < len(self._ticks) and self._ticks[whole] <= self._whole_until:
            whole += 1
        most = max(most, whole)
        out = list(zip(self._ticks[:most], self._rows[:most], strict=True))
        del self._ticks[:most]
        del self._rows[:most]
        return out
