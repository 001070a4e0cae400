"""The host's side of a drive's interpolated position buffer that takes position records on a grid
of ticks (CiA 402 IP mode: hal.canopen; the drive's side: firmware_sim.canopen.ip_buffer).

Each tick's command is a window of rows one tick apart (hal.base.JointCommand); `RowFeed` says from
which tick the drive's rows must be replaced and with what. A record is the joints' positions at a
tick of the grid (every `record_ticks`-th tick, the drive's interpolation period): the rows that
fall on the grid become records, and a record replaces the drive's records from its tick on.
Records wait here until the link has room for them (`take`: the nearest first), so a motion's
start or a change of mind reaches the drive over a few ticks, the nearest part first, without a
burst the bus cannot carry.

At rest, the grid extends to the rows' ends: a whole window whose first row is at rest (a hold, a
motion starting from rest) puts that row on the grid tick at or before it, and a window whose last
row is at rest puts that row on the grid tick after it, so the drive's records reach where the arm
stands still (a tail at rest, which its buffer holds). A change of mind while moving keeps the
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
        self.replaced = 0  # records queued and replaced before they went out

    def clear(self) -> None:
        self._ticks.clear()
        self._rows.clear()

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
        if whole and start != first and np.all(np.abs(rows[0, d : 2 * d]) < REST_RAD_S):
            ticks.insert(0, start - r)
            positions.insert(0, rows[0, :d])
        end = first + n - 1
        if (not ticks or ticks[-1] < end) and np.all(np.abs(rows[-1, d : 2 * d]) < REST_RAD_S):
            ticks.append(ticks[-1] + r if ticks else start)
            positions.append(rows[-1, :d])
        if not ticks:
            return
        keep = 0
        while keep < len(self._ticks) and self._ticks[keep] < ticks[0]:
            keep += 1
        self.replaced += len(self._ticks) - keep
        self._ticks[keep:] = ticks
        self._rows[keep:] = positions

    def take(self, most: int) -> list[tuple[int, np.ndarray]]:
        """Up to `most` records, the nearest first: (tick, positions rad)."""
        out = list(zip(self._ticks[:most], self._rows[:most], strict=True))
        del self._ticks[:most]
        del self._rows[:most]
        return out
