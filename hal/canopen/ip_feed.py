"""What a tick sends the axes in interpolated position mode: the window's new rows as records
(hal.row_feed, hal.record_queue: the nearest first, no more than the bus carries in a tick), or,
while the host stops the motion, the halt (hal.canopen.halt). Each as RPDO1's content per axis:
(axis, controlword, counts, SYNC counter of the record's tick)."""

from __future__ import annotations

import numpy as np

from hal.base import JointCommand
from hal.canopen.halt import DriveHalt, HaltStep
from hal.record_queue import RecordQueue
from hal.row_feed import RowFeed
from mk2spec import canopen as co

CW_FOLLOW_BUFFER = co.CW_ENABLE_OPERATION | co.CW_ENABLE_IP
CW_HALT_ON_PATH = CW_FOLLOW_BUFFER | co.CW_HALT


class IpFeed:
    def __init__(self, record_ticks: int, step_ns: int, dof: int, records_per_tick: int, rad_per_count):
        self._rows = RowFeed()
        self._records = RecordQueue(record_ticks, step_ns, dof)
        self._halt = DriveHalt()
        self._per_tick = records_per_tick
        self._rpc = rad_per_count
        self.step = HaltStep.NONE  # the halt's part in the last tick (BEGIN: the link reports it)

    def forget(self) -> None:
        """The drives' buffers were cleared (their set-up): the next window goes whole, no halt."""
        self._rows.forget()
        self._records.clear()
        self._halt.clear()

    def frames(self, cmd: JointCommand, counter: int, axes, tick0_ns: int, counts) -> list[tuple]:
        """This tick's RPDOs to the axes; `counts`: the link's counters (records, halts)."""
        self.step = step = self._halt.step(cmd, [ax.statusword for ax in axes])
        if step is HaltStep.BEGIN:
            counts["halts"] += 1
        elif step is HaltStep.END:  # the drives hold where they stopped: the next window whole
            self._rows.forget()
            self._records.clear()
        if self._halt.active:
            held = np.rint(cmd.position_rad / self._rpc).astype(np.int64).tolist()
            return [(ax, CW_HALT_ON_PATH, c, counter) for ax, c in zip(axes, held, strict=True)]
        update = self._rows.update(cmd)
        self._records.put(update, tick0_ns, whole=update.first_stamp_ns == cmd.stamp_ns)
        out = []
        for tick, q in self._records.take(self._per_tick):
            c = tick % co.SYNC_COUNTER_MAX + 1
            record = np.rint(q / self._rpc).astype(np.int64).tolist()
            out += [(ax, CW_FOLLOW_BUFFER, n, c) for ax, n in zip(axes, record, strict=True)]
            counts["records"] += 1
        return out
