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

import math
from dataclasses import dataclass

import numpy as np

from daemon.core.timing import Trajectory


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
        s, sd, sdd = seg.sample_s(tau)
        delta = seg.delta_rad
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
                float(seg.path_acceleration_1_s2),
            )
        )
    return SetpointTable(float(period_s), tuple(out))
