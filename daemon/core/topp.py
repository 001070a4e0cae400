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


def _passes_py(static, Q, R, us, ui, ls, li, ds):
    """TOPP-RA's two passes (compiled): backward, x_max_i = min(static_i, min_k (x_max_{i+1} +
    R_ik) / Q_ik); forward, from rest, the greatest admissible u that stays controllable."""
    n = ds.shape[0]
    k_rows = Q.shape[1]
    hi = np.zeros(n + 1)
    for i in range(n - 1, -1, -1):
        h = static[i]
        nxt = hi[i + 1]
        for k in range(k_rows):
            v = (nxt + R[i, k]) / Q[i, k]
            if v < h:
                h = v
        hi[i] = h if h > 0.0 else 0.0
    x = np.zeros(n + 1)
    for i in range(n):
        xi = x[i]
        d2 = 2.0 * ds[i]
        u_best = (hi[i + 1] - xi) / d2
        floor = -xi / d2
        for k in range(k_rows):
            v = us[i, k] * xi + ui[i, k]  # +inf where the row is no upper bound
            if v < u_best:
                u_best = v
            w = ls[i, k] * xi + li[i, k]  # -inf where the row is no lower bound
            if w > floor:
                floor = w
        if u_best < floor:  # round-off only: the backward pass made the set controllable
            u_best = floor
        nx = xi + d2 * u_best
        x[i + 1] = min(max(nx, 0.0), hi[i + 1])
    return x


_COMPILED = []


def _passes():
    """The passes compiled on first use (numba is imported here, not when this module is: the
    real-time process loads the trajectory classes without it)."""
    if not _COMPILED:
        from numba import njit

        _COMPILED.append(njit(cache=True)(_passes_py))
    return _COMPILED[0]


def _acceleration_rows(grid: PathGrid, amax: np.ndarray):
    """Per interval, 4 dof constraints a u + b x <= c: the acceleration at its start and its end

        start: q'(s_i) u + q'' x_i                   in [-a, a]
        end:   q'(s_i+1^-) u + q'' (x_i + 2 ds u)    in [-a, a]

    as bounds on u: u <= us x + ui (rows with a > 0), u >= ls x + li (a < 0); absent rows bound
    nothing (ui = +inf, li = -inf); rows with a = 0 bound x alone (b x <= c)."""
    ds = np.diff(grid.s)
    n = len(ds)
    a_end = grid.dq_end + 2.0 * ds[:, None] * grid.ddq
    A = np.concatenate([grid.dq_start, -grid.dq_start, a_end, -a_end], axis=1)  # (n, 4 dof)
    B = np.concatenate([grid.ddq, -grid.ddq, grid.ddq, -grid.ddq], axis=1)
    C = np.tile(np.concatenate([amax, amax, amax, amax]), (n, 1))
    up, lo = A > 1e-12, A < -1e-12
    pure = ~(up | lo)
    safe = np.where(up | lo, A, 1.0)
    us = np.where(up, -B / safe, 0.0)
    ui = np.where(up, C / safe, np.inf)
    ls = np.where(lo, -B / safe, 0.0)
    li = np.where(lo, C / safe, -np.inf)
    return up, lo, pure, us, ui, ls, li, B, C


def parameterize(grid: PathGrid, velocity_max: np.ndarray, acceleration_max: np.ndarray) -> PathTiming:
    """The time-optimal x(s) from rest to rest on the grid (TOPP-RA: backward then forward)."""
    s, dq0, dq1 = grid.s, grid.dq_start, grid.dq_end
    n = len(s) - 1
    vmax = np.asarray(velocity_max, dtype=float)
    amax = np.asarray(acceleration_max, dtype=float)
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
    cap[0] = cap[-1] = 0.0  # at rest at both ends
    cap[np.asarray(grid.rest, dtype=bool)] = 0.0

    up, lo, pure, us, ui, ls, li, B, C = _acceleration_rows(grid, amax)

    def x_below(coef: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Per interval, the largest x with coef x <= rhs on every row (rows with coef <= 0 hold
        for every x >= 0 here: x = 0 is always admissible)."""
        pos = coef > 1e-15
        bound = np.divide(rhs, coef, out=np.full_like(rhs, np.inf), where=pos)
        return np.min(np.where(pos, bound, np.inf), axis=1)

    # What does not depend on the next set: the pure-x rows, lower <= upper for every pair, and
    # some admissible u keeping x >= 0 (x + 2 ds u_upper(x) >= 0).
    static = np.minimum(cap[:-1], x_below(np.where(pure, B, 0.0), np.where(pure, C, np.inf)))
    pair_coef = (ls[:, :, None] - us[:, None, :]).reshape(n, -1)
    pair_rhs = (ui[:, None, :] - li[:, :, None]).reshape(n, -1)
    static = np.minimum(static, x_below(pair_coef, pair_rhs))
    static = np.minimum(static, x_below(-(1.0 + 2.0 * ds[:, None] * us), 2.0 * ds[:, None] * ui))
    # The next set: x + 2 ds u_lower(x) <= hi_{i+1} for every lower row: x <= (hi + R_k) / Q_k.
    Q = np.where(lo, 1.0 + 2.0 * ds[:, None] * ls, 0.0)
    R = np.where(lo, -2.0 * ds[:, None] * li, 0.0)
    reach = Q > 1e-15
    Qm = np.where(reach, Q, 1.0)
    Rm = np.where(reach, R, np.inf)  # rows that bound nothing: +inf
    xa = _passes()(np.maximum(static, 0.0), Qm, Rm, us, ui, ls, li, ds)
    u = (xa[1:] - xa[:-1]) / (2.0 * ds)
    sq = np.sqrt(xa)
    denom = sq[:-1] + sq[1:]
    dt = np.divide(2.0 * ds, denom, out=np.zeros_like(ds), where=denom > 0)
    return PathTiming(s.copy(), xa, u, np.concatenate([[0.0], np.cumsum(dt)]))
