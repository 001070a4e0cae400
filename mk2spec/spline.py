"""The interpolation the MK2 controller promises for a program-mode motion (MOVES), shared by
the controller (which follows it) and the driver (which checks the arm against it).

A motion is points p_0 .. p_{n-1} and a duration T. The points are equally spaced in time,
h = T / (n - 1), and interpolated by a cubic Hermite spline with central-difference tangents
m_k = (p_{k+1} - p_{k-1}) / 2h and m_0 = m_{n-1} = 0: the controller "assumes that the velocity
at the initial and final point should be zero" (the paper, section 3). The spline reproduces any
quadratic exactly, so the paper's piecewise-quadratic profiles (eqs. 11-23) are followed exactly
except in the intervals that contain a switch instant, where the position error is of order
A h^2 (docs/mk2-protocol.md has the figures). Every interpolated point is a fixed affine
combination of the uploaded points, so points on a straight line give a reference on that line.
"""

from __future__ import annotations

import math

import numpy as np

from mk2spec.motion import MotionSegment

# MOVES takes a motion whose spline velocity and mean accelerations are within this factor of the
# profile's bounds (the controller's TOO FAST check; the driver picks its points to pass it).
RATE_MARGIN = 1.02


def hermite_tangents(points: np.ndarray, h_s: float) -> np.ndarray:
    """Central-difference tangents, zero at both ends (the controller's rest-to-rest rule)."""
    m = np.zeros_like(points)
    if len(points) > 2:
        m[1:-1] = (points[2:] - points[:-2]) / (2.0 * h_s)
    return m


def hermite_sample(
    points: np.ndarray, tangents: np.ndarray, h_s: float, tau_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of the spline at times tau (clamped to [0, T]).

    points, tangents: (n, axes); tau: (k,). Returns three (k, axes) arrays."""
    n = len(points)
    tau = np.clip(np.asarray(tau_s, dtype=float), 0.0, (n - 1) * h_s)
    k = np.minimum((tau / h_s).astype(int), n - 2)
    u = (tau - k * h_s)[:, None] / h_s
    p0, p1, m0, m1 = points[k], points[k + 1], tangents[k] * h_s, tangents[k + 1] * h_s
    u2, u3 = u * u, u * u * u
    pos = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
    vel = ((6 * u2 - 6 * u) * p0 + (3 * u2 - 4 * u + 1) * m0 + (-6 * u2 + 6 * u) * p1 + (3 * u2 - 2 * u) * m1) / h_s
    acc = ((12 * u - 6) * p0 + (6 * u - 4) * m0 + (-12 * u + 6) * p1 + (6 * u - 2) * m1) / (h_s * h_s)
    return pos, vel, acc


def peak_rates(points: np.ndarray, h_s: float, per_interval: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Per axis: the spline's peak |velocity| (sampled densely) and the points' peak |second
    difference| / h^2, the mean acceleration around each point, which is what the torque bound
    (eq. 4) limits. (The spline's own acceleration is piecewise linear and overshoots the profile's
    within an interval that contains a switch instant; the drive's feedback absorbs that.)"""
    n = len(points)
    tau = np.linspace(0.0, (n - 1) * h_s, (n - 1) * per_interval + 1)
    _, vel, _ = hermite_sample(points, hermite_tangents(points, h_s), h_s, tau)
    acc = (
        np.abs(points[2:] - 2 * points[1:-1] + points[:-2]).max(axis=0) / (h_s * h_s)
        if n > 2
        else np.zeros(points.shape[1])
    )
    return np.abs(vel).max(axis=0), acc


class SplineMotion:
    """One MOVES motion as both sides see it: points (rad, equally spaced in time) over a duration."""

    def __init__(self, points_rad: np.ndarray, duration_s: float):
        self.points_rad = np.asarray(points_rad, dtype=float)
        self.duration_s = float(duration_s)
        self.h_s = self.duration_s / (len(self.points_rad) - 1)
        self.tangents = hermite_tangents(self.points_rad, self.h_s)

    def sample(self, tau_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration tau seconds into the motion (held at the ends)."""
        p, v, a = hermite_sample(self.points_rad, self.tangents, self.h_s, np.array([tau_s]))
        return p[0], v[0], a[0]

    @property
    def end_rad(self) -> np.ndarray:
        return self.points_rad[-1]

    complete = True  # every point is there (a streamed motion's come while it runs)

    @property
    def defined_until_s(self) -> float:
        """The spline time up to which the points define the reference: all of it."""
        return self.duration_s


def needed_at_s(index: int, h_s: float) -> float:
    """When the spline first uses point `index` (0-based) of a motion: the interval from k h to
    (k + 1) h joins points k and k + 1 with central-difference tangents, so it needs the points
    k - 1 .. k + 2, and point q is needed from (q - 2) h on (the first three at the start)."""
    return max(0.0, (index - 2) * h_s)


class StreamedSplineMotion(SplineMotion):
    """A motion whose first points are on the controller when it is queued and whose others come
    while it runs (`MOVES name i j ms STREAM`, docs/mk2-protocol.md "Streamed start"): the points
    not there yet are NaN. Points may come in any order; the spline is defined as far as the
    points held from the first on allow (needed_at_s), and a motion that reaches the end of that
    is late."""

    def __init__(self, points_rad: np.ndarray, duration_s: float):
        super().__init__(np.array(points_rad, dtype=float), duration_s)
        self.held = 0
        self._advance()

    @property
    def complete(self) -> bool:
        return self.held == len(self.points_rad)

    @property
    def defined_until_s(self) -> float:
        """The spline time up to which the points held define the reference."""
        return self.duration_s if self.complete else max(0.0, (self.held - 2) * self.h_s)

    def put(self, index: int, point_rad: np.ndarray) -> int:
        """Point `index` (0-based, not yet taken): stored; returns how many points the spline
        holds from the first on now."""
        if index < self.held:
            raise ValueError(f"point {index} is in use")
        self.points_rad[index] = point_rad
        self._advance()
        return self.held

    def take_back(self, held: int) -> None:
        """Forget every point from `held` on (a point the controller refused, and those after it)."""
        self.points_rad[held:] = np.nan
        self.held = held
        self.tangents = hermite_tangents(self.points_rad, self.h_s)

    def _advance(self) -> None:
        n = len(self.points_rad)
        while self.held < n and not np.isnan(self.points_rad[self.held, 0]):
            self.held += 1
        self.tangents = hermite_tangents(self.points_rad, self.h_s)


# --- the host's side: which points to send for a planned segment, and when -------------------
def points_at(seg: MotionSegment, rad_per_count: np.ndarray, n: int) -> np.ndarray:
    """The segment's planned position at n equally spaced instants, in counts: (n, axes)."""
    return np.rint(seg.sample_q(np.linspace(0.0, seg.duration_s, n))[0] / rad_per_count)


def spline_error_rad(
    seg: MotionSegment, points_counts: np.ndarray, rad_per_count: np.ndarray, step_s: float = 0.002
) -> np.ndarray:
    """Per axis: how far the controller's spline through the points (mk2spec.spline, the contract
    it follows) strays from the planned profile at the same instant, sampled every `step_s`."""
    t = np.arange(0.0, seg.duration_s + step_s / 2, step_s)
    spline = SplineMotion(points_counts * rad_per_count, seg.duration_s)
    pos, _, _ = hermite_sample(spline.points_rad, spline.tangents, spline.h_s, t)
    return np.abs(pos - seg.sample_q(t)[0]).max(axis=0)


def segment_points(
    seg: MotionSegment,
    rad_per_count: np.ndarray,
    interval_s: float,
    min_points: int = 5,
    tolerance_rad: np.ndarray | None = None,
    max_interval_s: float | None = None,
    velocity_max=None,
    acceleration_max=None,
) -> np.ndarray:
    """The segment's profile sampled at equally spaced instants, in counts: (n, axes).

    With a `tolerance_rad`: the fewest points, `interval_s` to `max_interval_s` apart, whose
    spline (the controller's, computed here as it will) stays within the tolerance of the planned
    profile on every axis and within the velocity and acceleration bounds the controller checks
    (MOVES' TOO FAST); else every `interval_s`. At 9600 baud a point costs 41 bytes: sparser points
    where the profile allows keep the line ahead of the arm."""
    dense = max(min_points, math.ceil(seg.duration_s / interval_s) + 1)
    if tolerance_rad is None or max_interval_s is None or max_interval_s <= interval_s:
        return points_at(seg, rad_per_count, dense)
    sparsest = max(min_points, math.ceil(seg.duration_s / max_interval_s) + 1)

    def passing(n: int) -> np.ndarray | None:
        pts = points_at(seg, rad_per_count, n)
        if np.any(spline_error_rad(seg, pts, rad_per_count) > tolerance_rad):
            return None
        if velocity_max is not None:  # what MOVES checks (firmware_sim.controller)
            vel, acc = peak_rates(pts * rad_per_count, seg.duration_s / (n - 1))
            if np.any(vel > RATE_MARGIN * velocity_max) or np.any(acc > RATE_MARGIN * acceleration_max):
                return None
        return pts

    # Bisection over the count (the spline's error falls about as h^2): about five candidates, and
    # the count it lands on is one that passed. (A ladder of six fixed counts, before, kept a
    # smooth transfer at 35 points where 28 passed.) The error is not monotone in the count,
    # though: it depends on where the profile's switch instants fall between the points (a
    # rest-to-rest triangle is followed about 3x closer with its switch mid-interval than at a
    # point), so the counts below the one found are tried from the sparsest up, and the first that
    # passes is kept (the greenhouse's first transfer, 0.3 s: 8 -> 6 points, 0.09 s less line).
    best, lo, hi = None, sparsest, dense
    while lo < hi:
        mid = (lo + hi) // 2
        pts = passing(mid)
        if pts is None:
            lo = mid + 1
        else:
            best, hi = pts, mid
    if best is None:
        return points_at(seg, rad_per_count, dense)
    for n in range(sparsest, len(best) - 1):  # len(best) - 1 failed in the bisection already
        pts = passing(n)
        if pts is not None:
            return pts
    return best


def stream_prefix(
    line_bytes: list[int], h_s: float, byte_s: float, lead_s: float, reply_s: float = 0.0, earliest_s: float = 0.0
) -> int:
    """How many of a motion's points go up before its `MOVES ... STREAM`; len(line_bytes): all of
    them, a streamed start gains nothing.

    Times from the first point's line on; the line carries a byte every `byte_s`, c[q] is when
    point q is through. The motion starts at the earliest when its MOVES is in (c[k - 1], k points
    first) and when the controller is done with what is queued before it (`earliest_s`); the points
    after it go once the MOVES is answered (`reply_s`: its line and its answer). Each must be there
    `lead_s` before the spline needs it (mk2spec.spline.needed_at_s), so k must satisfy, for every
    q >= k: c[q] + reply_s + lead_s - needed(q) <= max(c[k - 1], earliest_s), a suffix maximum.
    Of the k that do, the largest whose MOVES is still in by `earliest_s`: as few points as
    possible come while the arm runs (a line that falters then can make one late)."""
    n = len(line_bytes)
    c = np.cumsum(np.asarray(line_bytes, dtype=float) * byte_s)
    need = np.array([needed_at_s(q, h_s) for q in range(n)])
    suffix = np.maximum.accumulate((c + reply_s + lead_s - need)[::-1])[::-1]
    fits = int(np.searchsorted(c, earliest_s, side="right"))  # points through by earliest_s
    for k in range(3, n):  # 3 at least: the first interval needs them
        if max(c[k - 1], earliest_s) >= suffix[k]:
            return min(max(k, fits), n)
    return n
