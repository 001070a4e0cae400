"""The setpoint table: every tick's setpoint of a timed path, computed when the plan is made.

The real-time loop ticks on the grid t0 + k * period and each line starts on a tick, so the
setpoints of line k are its minimum-time profile (eqs. 11-12 or 15-18, scaled onto the line by
eqs. 14 and 21) sampled at tau = 0, period, 2 period, ... < t^k. The tick only looks its row up:
no profile arithmetic, no allocation. A skipped tick skips a row; the row index is the elapsed
time in whole periods, so the grid never drifts.

Besides q, q' and q'' the table keeps the path parameter s and s' of each row: a stop on the line
(`Executor.stop`) starts from them.

The look-ahead: each line's rows are also kept packed, one row [q, q', q''] after another, followed
by one row holding the line's end at rest (what the setpoints do there: hold it until the arm is in
position). A tick that streams row k can hand the controller rows k+1 .. k+ahead_rows in one slice,
so a controller with a buffer (a drive's interpolation buffer, mk2spec.row_buffer) follows the line
itself through a stall of the host up to `ahead_s` long (the span). `ahead_rows` covers the span
and, beyond it, the stretch of path a stop along the rows needs from the planned speed
(`brake_s`, mk2spec.row_buffer.brake_rows at the motion's own peak accelerations, which the
drive's bounds are at least): a stall up to the span never reaches the arm, a longer one is the
drive's UNDERRUN stop on the path.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from mk2spec.motion import Motion, MotionKind
from mk2spec.row_buffer import brake_rows


class CurveStop:
    """A protective stop on a smooth motion's own path: from (s, s') the tick decelerates at the
    greatest rate every joint's acceleration bound admits at that point of the path (q' s'' +
    q'' s'^2 within 97% of the bound: the rest covers the tick's step), and evaluates the path at
    the new s, so the arm stays on the path that was proved free. A few float operations per
    tick; the pieces come from the plan."""

    MARGIN = 0.97

    def __init__(self, path, acceleration_max):
        self.length = path.length
        self._pieces = [(p.s0, p.q0.tolist(), p.dq0.tolist(), p.ddq.tolist()) for p in path.pieces]
        self._starts = [p.s0 for p in path.pieces]
        self._amax = [float(a) for a in acceleration_max]
        self._path = path

    @classmethod
    def of(cls, seg) -> CurveStop:
        return cls(seg.path, seg.amax_rad_s2)

    def _piece(self, s: float):
        k = min(max(bisect.bisect_right(self._starts, s) - 1, 0), len(self._pieces) - 1)
        return self._pieces[k]

    def deceleration(self, s: float, x: float) -> float:
        """The greatest admissible deceleration (> 0) at s with s'^2 = x."""
        s0, _, dq0, ddq = self._piece(s)
        t = s - s0
        best = None
        for factor in (self.MARGIN, 1.0):
            lo, hi = -math.inf, math.inf
            for j, a in enumerate(self._amax):
                d1 = dq0[j] + ddq[j] * t
                c = ddq[j] * x
                a *= factor
                if abs(d1) > 1e-12:
                    u1, u2 = (-a - c) / d1, (a - c) / d1
                    lo, hi = max(lo, min(u1, u2)), min(hi, max(u1, u2))
            if lo <= hi:
                best = lo
                break
        if best is None:
            best = lo
        return max(-best, 1e-6)

    def point(self, s: float, sd: float, sdd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s0, q0, dq0, ddq = self._piece(s)
        t = s - s0
        q = np.array([q0[j] + dq0[j] * t + 0.5 * ddq[j] * t * t for j in range(len(q0))])
        dq = np.array([dq0[j] + ddq[j] * t for j in range(len(q0))])
        return q, dq * sd, dq * sdd + np.array(ddq) * (sd * sd)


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
    # (rows + ahead_rows, 3 dof): row k is [q, q', q''] at tau = k * period, then the end held
    packed: np.ndarray | None = None

    @property
    def rows(self) -> int:
        return int(self.s.shape[0])


@dataclass(frozen=True)
class SetpointTable:
    period_s: float
    segments: tuple[SegmentTable, ...]
    ahead_rows: int = 0  # rows of look-ahead each tick can hand on (SegmentTable.packed)
    span_s: float = 0.0  # the host stall the look-ahead rides through
    brake_s: float = 0.0  # the path beyond the span a stop along the rows needs
    lead_rows: int = 0  # what the drive must hold at the start for a stall of the span from there

    @property
    def rows(self) -> int:
        return sum(seg.rows for seg in self.segments)

    @property
    def nbytes(self) -> int:
        return sum(
            a.nbytes
            for seg in self.segments
            for a in (seg.position_rad, seg.velocity_rad_s, seg.acceleration_rad_s2, seg.s, seg.sd_1_s, seg.packed)
            if a is not None
        )


SPAN_S = 0.200  # the default span: every backend holds this much of the future (issue: host stalls)


def build_table(trajectory: Motion, period_s: float, ahead_s: float = SPAN_S) -> SetpointTable:
    """Sample every segment of the trajectory on the loop's grid (vectorised, once per plan), with
    the look-ahead for a span of `ahead_s` and the stop beyond it."""
    if not period_s > 0:
        raise ValueError(f"setpoint table: period must be > 0 s, got {period_s}")
    if not ahead_s >= 0:
        raise ValueError(f"setpoint table: ahead_s must be >= 0 s, got {ahead_s}")
    out = []
    smooth = trajectory.kind is MotionKind.SMOOTH  # its stop runs on its curve (CurveStop)
    for seg in trajectory.segments:
        rows = max(1, math.ceil(seg.duration_s / period_s - 1e-9))  # every tau = k * period < t^k
        tau = np.arange(rows) * period_s
        delta = seg.delta_rad
        q, qd, qdd, s, sd = seg.sample_q(tau)
        arrays = [np.ascontiguousarray(q), np.ascontiguousarray(qd), np.ascontiguousarray(qdd), s.copy(), sd.copy()]
        dof = delta.shape[0]
        held = np.zeros((1, 3 * dof))
        held[:, :dof] = seg.end_rad
        packed = np.concatenate((np.hstack(arrays[:3]), held))
        for a in (*arrays, packed):
            a.setflags(write=False)
        out.append(
            SegmentTable(
                *arrays,
                seg.start_rad.copy(),
                delta.copy(),
                seg.end_rad.copy(),
                float(seg.duration_s),
                0.0 if smooth else float(seg.path_acceleration_1_s2),
                CurveStop.of(seg) if smooth else None,
                packed,
            )
        )
    if ahead_s == 0 or not out:  # no look-ahead, or nothing to move (a plan to where the arm is)
        return SetpointTable(float(period_s), tuple(out))
    peaks = np.max([seg.peak_acceleration_rad_s2 for seg in trajectory.segments], axis=0)
    needs = [brake_rows(seg.packed, period_s, peaks) for seg in out]
    brake_s = max(int(need.max()) for need in needs) * period_s
    ahead_rows = math.ceil((ahead_s + brake_s) / period_s - 1e-9)
    return SetpointTable(
        float(period_s), tuple(out), ahead_rows, float(ahead_s), brake_s, lead_rows(needs[0], ahead_s, period_s)
    )


def lead_rows(need: np.ndarray, span_s: float, period_s: float) -> int:
    """The rows from a motion's start the drive must hold so that a stall of up to the span from
    its very first row still ends with the brake the arm then needs held: max over k <= the span's
    rows of k + need[k] (the first segment's brake_rows), and the span itself at least. Less than
    span + brake_s: the arm is slow near the start, and its stop short."""
    span_rows = math.ceil(span_s / period_s - 1e-9)
    k = np.arange(min(span_rows + 1, need.shape[0]))
    return int(max(span_rows, int(np.max(k + need[k]))))


def warm_up() -> None:
    """Compile the brake's kernels (or load them compiled) now, before the first plan's table."""
    from mk2spec.brake_kernel import warm_up as warm_brakes

    warm_brakes()
