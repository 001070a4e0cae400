"""Time-optimal parameterisation of a path under per-joint velocity and acceleration bounds.

The path q(s), s in [0, S], is given on a grid s_0 < ... < s_N with q'(s_i) and, per interval,
a constant q'' (lines: 0; parabolic blends: constant). With x = s'^2 and u = s'' constant on each
interval (x_{i+1} = x_i + 2 (s_{i+1} - s_i) u_i), every joint's velocity and acceleration are

    q_j' sqrt(x)            |.| <= v_j
    q_j' u + q_j'' x        |.| <= a_j

This is the problem of Kunz & Stilman (2012) and TOPP-RA (Pham & Pham 2018); the method here is
TOPP-RA's: a backward pass computes the controllable set K_i = [0, x_i^max] (the states from which
the end can still be reached at rest), a forward pass takes the greatest admissible u at each step
that stays controllable. With one path parameter every constraint is linear in (u, x), so each
set is an interval found in closed form (no LP solver).

Between grid points the bounds hold too, not only at them: on an interval q' and x are linear in
s and q'', u constant, so the acceleration is linear in s and is constrained at both ends of its
interval; the velocity cap at a grid point uses the largest |q'| of the intervals touching it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PathGrid:
    """The path on a grid: s (N+1,); per interval i (N, dof): q' at its start and at its end seen
    from inside it (they differ from the neighbours' only at a corner) and its constant q'';
    rest (N+1,): the points where the arm must be at rest (the ends, corners)."""

    s: np.ndarray
    dq_start: np.ndarray
    dq_end: np.ndarray
    ddq: np.ndarray
    rest: np.ndarray


@dataclass(frozen=True)
class PathTiming:
    """The parameterisation: x = s'^2 at the grid points, u = s'' per interval, and the times."""

    s: np.ndarray  # (N+1,)
    x: np.ndarray  # (N+1,)
    u: np.ndarray  # (N,)
    t: np.ndarray  # (N+1,) time at each grid point

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s, s', s'' at times t (vectorised; constant acceleration on each interval)."""
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.u) - 1)
        tau = t - self.t[i]
        sd0 = np.sqrt(self.x[i])
        u = self.u[i]
        s = self.s[i] + sd0 * tau + 0.5 * u * tau * tau
        sd = np.maximum(sd0 + u * tau, 0.0)
        return np.minimum(s, self.s[-1]), sd, np.where(t >= self.duration_s, 0.0, u)


def _solve_py(cap, ds, dq0, dq1, ddq, amax, x0):
    """x = s'^2 at the grid points, and the controllable set's tops (compiled): per interval the
    bounds that do not depend on the next set (the velocity cap, the pure-x rows, every lower row
    below every upper row, some admissible u keeping x >= 0); TOPP-RA's backward pass, x_max_i =
    min(static_i, min over the lower rows of x with x + 2 ds u_lower(x) <= x_max_{i+1}); then the
    forward pass from x0 (0: rest; a caller starting above x_max_0 brakes onto the set first,
    `parameterize`), the greatest admissible u that stays controllable.

    Interval i's 4 dof acceleration rows a u + b x <= c, at its start and at its end:

        start: q'(s_i) u + q'' x_i                   in [-a, a]
        end:   q'(s_i+1^-) u + q'' (x_i + 2 ds u)    in [-a, a]

    a > 0: an upper bound on u, u <= us x + ui; a < 0: a lower one, u >= ls x + li; a = 0: a
    bound on x alone. amax is per interval (n, dof)."""
    n, dof = dq0.shape
    rows = 4 * dof
    A, B, C = np.empty(rows), np.empty(rows), np.empty(rows)
    us, ui, ls, li = np.empty((n, rows)), np.empty((n, rows)), np.empty((n, rows)), np.empty((n, rows))
    static = np.empty(n)
    for i in range(n):
        for j in range(dof):
            a_end = dq1[i, j] + 2.0 * ds[i] * ddq[i, j]
            A[j], B[j], C[j] = dq0[i, j], ddq[i, j], amax[i, j]
            A[dof + j], B[dof + j], C[dof + j] = -dq0[i, j], -ddq[i, j], amax[i, j]
            A[2 * dof + j], B[2 * dof + j], C[2 * dof + j] = a_end, ddq[i, j], amax[i, j]
            A[3 * dof + j], B[3 * dof + j], C[3 * dof + j] = -a_end, -ddq[i, j], amax[i, j]
        h = cap[i]
        d2 = 2.0 * ds[i]
        for r in range(rows):
            a = A[r]
            us[i, r], ui[i, r], ls[i, r], li[i, r] = 0.0, np.inf, 0.0, -np.inf  # a row that bounds nothing
            if a > 1e-12:
                us[i, r], ui[i, r] = -B[r] / a, C[r] / a
                coef = -(1.0 + d2 * us[i, r])  # x + 2 ds u_upper(x) >= 0
                if coef > 1e-15:
                    h = min(h, d2 * ui[i, r] / coef)
            elif a < -1e-12:
                ls[i, r], li[i, r] = -B[r] / a, C[r] / a
            elif B[r] > 1e-15:
                h = min(h, C[r] / B[r])
        for lr in range(rows):
            if A[lr] < -1e-12:
                for ur in range(rows):
                    if A[ur] > 1e-12:
                        coef = ls[i, lr] - us[i, ur]
                        if coef > 1e-15:
                            h = min(h, (ui[i, ur] - li[i, lr]) / coef)
        static[i] = max(h, 0.0)
    hi = np.zeros(n + 1)
    for i in range(n - 1, -1, -1):
        h = static[i]
        d2 = 2.0 * ds[i]
        for r in range(rows):
            if li[i, r] > -np.inf:  # a lower row
                q = 1.0 + d2 * ls[i, r]
                if q > 1e-15:
                    h = min(h, (hi[i + 1] - d2 * li[i, r]) / q)
        hi[i] = h if h > 0.0 else 0.0
    x = np.zeros(n + 1)
    x[0] = min(x0, hi[0])
    for i in range(n):
        xi = x[i]
        d2 = 2.0 * ds[i]
        u_best = (hi[i + 1] - xi) / d2
        floor = -xi / d2
        for r in range(rows):
            v = us[i, r] * xi + ui[i, r]  # +inf where the row is no upper bound
            if v < u_best:
                u_best = v
            w = ls[i, r] * xi + li[i, r]  # -inf where the row is no lower bound
            if w > floor:
                floor = w
        if u_best < floor:  # round-off only: the backward pass made the set controllable
            u_best = floor
        x[i + 1] = min(max(xi + d2 * u_best, 0.0), hi[i + 1])
    return x, hi


_COMPILED = []


def _solve():
    """`_solve_py` compiled on first use (numba is imported here, not when this module is: the
    real-time process loads the trajectory classes without it)."""
    if not _COMPILED:
        from numba import njit

        _COMPILED.append(njit(cache=True)(_solve_py))
    return _COMPILED[0]


def parameterize(
    grid: PathGrid,
    velocity_max: np.ndarray,
    acceleration_max: np.ndarray,
    arrival: tuple[np.ndarray, float] | None = None,
    x0: float = 0.0,
    brake_amax: np.ndarray | None = None,
) -> PathTiming:
    """The time-optimal x(s) to rest at the grid's end (TOPP-RA: backward then forward), from rest
    or, with `x0` > 0, from s' = sqrt(x0) at its start (a motion in progress, re-timed along its
    path: daemon.core.retime). Where x0 lies above the controllable set of these bounds (a speed
    override slowed them), the arm first brakes along the path at `brake_amax` (the joints' own
    bounds) until it is on the set, then goes on at these.

    With `arrival` (per-joint bounds, seconds: the robot profile's drive arrival, as
    daemon.core.timing) the intervals of the last z seconds of the optimum are solved again with
    the arrival bounds; the end is then slower, so they cover at least those z seconds."""
    amax = np.asarray(acceleration_max, dtype=float)
    brake = amax if brake_amax is None else np.asarray(brake_amax, dtype=float)
    timing = _parameterize(grid, velocity_max, amax, x0, brake)
    if arrival is None or arrival[1] <= 0 or np.all(np.asarray(arrival[0]) >= acceleration_max):
        return timing
    per_interval = np.repeat(amax[None, :], len(grid.s) - 1, axis=0)
    first = max(int(np.searchsorted(timing.t, timing.duration_s - arrival[1], side="right")) - 1, 0)
    per_interval[first:] = np.minimum(per_interval[first:], np.asarray(arrival[0], dtype=float))
    return _parameterize(grid, velocity_max, per_interval, x0, brake)


def _parameterize(
    grid: PathGrid, velocity_max: np.ndarray, acceleration_max: np.ndarray, x0: float, brake_amax: np.ndarray
) -> PathTiming:
    s, dq0, dq1 = grid.s, grid.dq_start, grid.dq_end
    n = len(s) - 1
    vmax = np.asarray(velocity_max, dtype=float)
    amax = np.ascontiguousarray(np.broadcast_to(np.asarray(acceleration_max, dtype=float), (n, dq0.shape[1])))
    ds = np.diff(s)
    # Velocity caps: x <= (v_j / |q_j'|)^2 with the largest |q'| of the intervals touching the
    # point (q' is linear on an interval, x too: their product's bound holds between the points).
    width = np.maximum(np.abs(dq0), np.abs(dq1))
    speed = np.zeros((n + 1, dq0.shape[1]))
    speed[:-1] = width
    speed[1:] = np.maximum(speed[1:], width)
    moving = speed > 1e-12
    ratio = np.divide(vmax, speed, out=np.full_like(speed, np.inf), where=moving)
    cap = np.min(ratio * ratio, axis=1)
    rest = np.asarray(grid.rest, dtype=bool).copy()
    rest[0] = x0 <= 0.0  # at rest at the start unless the motion is under way
    rest[-1] = True  # and at the end
    cap[rest] = 0.0
    args = [cap, ds, dq0, dq1, grid.ddq, amax]
    xa, top = _solve_kernel(args, x0)
    if x0 > top[0] * (1.0 + 1e-9) + 1e-15:
        braked, i = _brake_onto(grid, top, brake_amax, x0)
        xa = np.concatenate((braked[:-1], _solve_kernel([a[i:] for a in args], float(braked[-1]))[0]))
    u = (xa[1:] - xa[:-1]) / (2.0 * ds)
    sq = np.sqrt(xa)
    denom = sq[:-1] + sq[1:]
    dt = np.divide(2.0 * ds, denom, out=np.zeros_like(ds), where=denom > 0)
    return PathTiming(s.copy(), xa, u, np.concatenate([[0.0], np.cumsum(dt)]))


def _solve_kernel(args: list[np.ndarray], x0: float) -> tuple[np.ndarray, np.ndarray]:
    """The compiled passes on (cap, ds, dq0, dq1, ddq, amax): x from x0, and the set's tops. One
    argument type (float64, C order, writable: a read-only array is a type of its own, compiled
    again, inside a plan's budget): daemon.core.kernel._arg."""
    return _solve()(*(np.require(a, dtype=float, requirements=("C", "W")) for a in args), float(x0))


def _brake_onto(grid: PathGrid, top: np.ndarray, amax: np.ndarray, x0: float) -> tuple[np.ndarray, int]:
    """From x0 above the controllable set's tops `top`, braking along the path at the bounds
    `amax`, interval by interval, no harder than lands on the set: x at the grid points braked
    through, and the index of the first point on the set. Every joint's acceleration on an
    interval is linear in (u, x) at its two ends (the module docstring): each row bounds u."""
    x, xs = x0, [x0]
    a = np.concatenate((amax, amax))
    for i in range(len(grid.s) - 1):
        if x <= top[i] * (1.0 + 1e-9) + 1e-15:
            return np.array(xs), i
        d2 = 2.0 * (grid.s[i + 1] - grid.s[i])
        c = np.concatenate((grid.dq_start[i], grid.dq_end[i] + d2 * grid.ddq[i]))
        b = np.concatenate((grid.ddq[i], grid.ddq[i])) * x
        rows = np.abs(c) > 1e-12
        ends = np.stack(((-a[rows] - b[rows]) / c[rows], (a[rows] - b[rows]) / c[rows]))
        u_lo = max(float(ends.min(axis=0).max(initial=-np.inf)), -x / d2)
        u_hi = float(ends.max(axis=0).min(initial=np.inf))
        u = max(min((top[i + 1] - x) / d2, u_hi), u_lo)
        x = max(x + d2 * u, 0.0)
        xs.append(x)
    raise ValueError(f"time-optimal re-timing: from s'^2 = {x0:.6g} the path's end cannot be reached at rest")
