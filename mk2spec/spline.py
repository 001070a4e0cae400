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

import numpy as np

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
