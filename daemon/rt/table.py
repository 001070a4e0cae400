"""The setpoint table: every tick's setpoint of a timed path, computed when the plan is made.

The real-time loop ticks on the grid t0 + k * period and each line starts on a tick, so the
setpoints of line k are its minimum-time profile (eqs. 11-12 or 15-18, scaled onto the line by
eqs. 14 and 21) sampled at tau = 0, period, 2 period, ... < t^k. The tick only looks its row up:
no profile arithmetic, no allocation. A skipped tick skips a row; the row index is the elapsed
time in whole periods, so the grid never drifts.

Besides q, q' and q'' the table keeps the path parameter s and s' of each row: a stop on the line
(`Executor.stop`) starts from them.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from daemon.core.timing import Trajectory


class CurveStop:
    """A protective stop on a smooth motion's own path: from (s, s') the tick decelerates at the
    greatest rate every joint's bound admits there (the lower bound of s'' in daemon.core.topp,
    a few float operations per tick from tables made at plan time), and evaluates the path at the
    new s, so the arm stays on the path that was proved free."""

    def __init__(self, path, grid_s, lower_slope, lower_intercept):
        self.path = path
        self._s = grid_s.tolist()
        self._ls = [row.tolist() for row in lower_slope]
        self._li = [row.tolist() for row in lower_intercept]
        self._pieces = [(p.s0, p.q0, p.dq0, p.ddq) for p in path.pieces]
        self._starts = [p.s0 for p in path.pieces]
        self.length = path.length

    @classmethod
    def of(cls, seg) -> CurveStop:
        from daemon.core.topp import deceleration_bounds

        grid = seg.path.grid(0.005)
        ls, li = deceleration_bounds(grid, seg.amax_rad_s2)
        return cls(seg.path, grid.s, ls, li)

    def deceleration(self, s: float, x: float) -> float:
        """The most negative admissible s'' at (s, s'^2), as a positive number."""
        i = min(max(bisect.bisect_right(self._s, s) - 1, 0), len(self._ls) - 1)
        best = -math.inf
        for a, b in zip(self._ls[i], self._li[i], strict=True):
            v = a * x + b
            if v > best:
                best = v
        return max(-best, 1e-6) if best > -math.inf else 1e-6

    def point(self, s: float, sd: float, sdd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = min(max(bisect.bisect_right(self._starts, s) - 1, 0), len(self._pieces) - 1)
        s0, q0, dq0, ddq = self._pieces[k]
        t = s - s0
        dq = dq0 + ddq * t
        return q0 + dq0 * t + 0.5 * ddq * t * t, dq * sd, dq * sdd + ddq * (sd * sd)


@dataclass(frozen=True)
class SegmentTable:
    """One straight line (eq. 10) at the loop period: row k is tau = k * period."""

    position_rad: np.ndarray  # (rows, dof)
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    s: np.ndarray  # (rows,) path parameter in [0, 1)
    sd_1_s: np.ndarray  # (rows,) s'
    start_rad: np.ndarray
    delta_rad: np.ndarray
    end_rad: np.ndarray
    duration_s: float
    path_acceleration_1_s2: float
    curve: CurveStop | None = None  # a smooth motion: how to stop on its path (s, s' are its arc length)

    @property
    def rows(self) -> int:
        return int(self.s.shape[0])


@dataclass(frozen=True)
class SetpointTable:
    period_s: float
    segments: tuple[SegmentTable, ...]

    @property
    def rows(self) -> int:
        return sum(seg.rows for seg in self.segments)

    @property
    def nbytes(self) -> int:
        return sum(
            a.nbytes
            for seg in self.segments
            for a in (seg.position_rad, seg.velocity_rad_s, seg.acceleration_rad_s2, seg.s, seg.sd_1_s)
        )


def build_table(trajectory: Trajectory, period_s: float) -> SetpointTable:
    """Sample every segment of the trajectory on the loop's grid (vectorised, once per plan)."""
    if not period_s > 0:
        raise ValueError(f"setpoint table: period must be > 0 s, got {period_s}")
    out = []
    for seg in trajectory.segments:
        rows = max(1, math.ceil(seg.duration_s / period_s - 1e-9))  # every tau = k * period < t^k
        tau = np.arange(rows) * period_s
        delta = seg.delta_rad
        if hasattr(seg, "sample_q"):  # a smooth motion (daemon.core.smooth): sampled along its path
            q, qd, qdd, s, sd = seg.sample_q(tau)
            arrays = [np.ascontiguousarray(q), np.ascontiguousarray(qd), np.ascontiguousarray(qdd), s, sd]
        else:
            s, sd, sdd = seg.sample_s(tau)
            arrays = [
                np.ascontiguousarray(s[:, None] * delta + seg.start_rad),
                np.ascontiguousarray(sd[:, None] * delta),
                np.ascontiguousarray(sdd[:, None] * delta),
                s.copy(),
                sd.copy(),
            ]
        for a in arrays:
            a.setflags(write=False)
        out.append(
            SegmentTable(
                *arrays,
                seg.start_rad.copy(),
                delta.copy(),
                seg.end_rad.copy(),
                float(seg.duration_s),
                float(getattr(seg, "path_acceleration_1_s2", 0.0)),
                CurveStop.of(seg) if hasattr(seg, "sample_q") else None,
            )
        )
    return SetpointTable(float(period_s), tuple(out))
