"""The host's side of a drive's interpolation buffer: each tick's setpoint and look-ahead rows in,
only what the drive does not hold yet out.

A tick's command is a window of rows: the setpoint at its stamp, then `ahead` rows a step apart
(hal.base.JointCommand). Consecutive windows of one motion overlap in all but their last rows, so
a link that sent every window whole would carry the span again every tick (at 4 ms rows and a
0.45 s window, 120 rows a tick). `RowFeed.update` compares the new window with what it sent
(`np.array_equal` over the overlap: a few microseconds) and answers the first stamp from which the
drive's rows must be replaced and the rows from there: the window's new tail while the motion
runs as planned, the window whole when the host changed its mind (a stop, a new motion), nothing
while the arm is held. The drive replaces its rows from that stamp on (mk2spec.row_buffer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.base import JointCommand


@dataclass(frozen=True)
class RowUpdate:
    first_stamp_ns: int  # the stamp of rows[0]; the drive's rows from here on are replaced
    step_ns: int  # 0: a setpoint without a buffer (the drive extrapolates it, the old stream)
    rows: np.ndarray  # (n, 3 dof) [q, q', q'']; n = 0: nothing new (the host is alive)


class RowFeed:
    """What the drive holds, as this host sent it: the last window, from its first stamp."""

    def __init__(self):
        self._stamp_ns = 0
        self._step_ns = 0
        self._rows: np.ndarray | None = None

    def forget(self) -> None:
        """The drive's buffer was cleared (a reset, a reconnect): the next window goes whole."""
        self._rows = None

    def update(self, cmd: JointCommand) -> RowUpdate:
        head = np.concatenate((cmd.position_rad, cmd.velocity_rad_s, cmd.acceleration_rad_s2))[None, :]
        if cmd.ahead is None or not len(cmd.ahead) or cmd.ahead_step_ns <= 0:
            self._rows = None  # a setpoint alone: the drive drops its buffer and extrapolates it
            return RowUpdate(cmd.stamp_ns, 0, head)
        window = np.concatenate((head, cmd.ahead))
        step = cmd.ahead_step_ns
        sent, update = self._rows, None
        if sent is not None and step == self._step_ns:
            k, late = divmod(cmd.stamp_ns - self._stamp_ns, step)
            overlap = min(len(sent) - k, len(window))
            if not late and 0 <= k < len(sent):
                same = np.all(window[:overlap] == sent[k : k + overlap], axis=1)
                first = overlap if same.all() else int(np.argmin(same))
                update = RowUpdate(cmd.stamp_ns + first * step, step, window[first:])
        if update is None:
            update = RowUpdate(cmd.stamp_ns, step, window)
        self._stamp_ns, self._step_ns, self._rows = cmd.stamp_ns, step, window
        return update
