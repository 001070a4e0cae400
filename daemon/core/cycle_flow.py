"""The pick cycle that flows (issue #34): the arm stops only where the gripper acts.

A fruit's motions are put end to end and blended (daemon.core.smooth, the paper's future work,
section 5) where the arm need not be still:

    transfer + approach              the current pose to the grasp: at rest there, the gripper closes
    [detach +] retreat + to-drop     the grasp to the drop: at rest there, the gripper opens

(the pull detach is the retreat's first 3 cm; a twist stays a motion of its own at the grasp).
Every line of the joined polygon was certified where it was planned (the transfer's and the
to-drop's search, the approach's and the retreat's Cartesian lines: daemon.core.cycle); each
blend is certified like the smooth path's (daemon.core.line_validator), and the whole is timed in
minimum time along the path (TOPP, daemon.core.topp) and re-certified with fcl
(PickPlanner.flow). The drive's arrival is modelled at the two stops only.

The Cartesian stretches keep their promise: the approach's last `straight_m` (and the retreat's
first) stays a straight line of the TCP within `tcp_tolerance_m`. A blend inside a stretch (a
via point of a split Cartesian line) is allowed only where its own proved TCP deviation keeps the
tolerance; the blend where the stretch meets the transfer (or the to-drop) only where its end
inside the stretch leaves at least `straight_m` of straight line to the grasp. The deviation is
proved as the lines' is (daemon.core.cycle: a grid plus the TCP's displacement bound between its
points): along a blend q'(s) = d0 + q'' (s - s0) is linear, so each joint's speed is at most the
larger of its ends'.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.smooth import Piece

_GRID = 32  # points per line or blend in the deviation bound


def deviation_bound_m(kin, rho_tcp: np.ndarray, q: np.ndarray, speed: np.ndarray, ds: float, pa, pb) -> float:
    """A proved upper bound on the TCP's distance from segment pa-pb along a joint path sampled
    at `q` (rows `ds` apart in its parameter), each joint moving at most `speed` per unit of it:
    the worst sample plus the TCP's displacement bound over half a step (mk2spec.robot.bounds)."""
    tcp, _ = kin.tcp(q)
    pa, pb = np.asarray(pa, dtype=float), np.asarray(pb, dtype=float)
    seg = pb - pa
    length2 = float(seg @ seg)
    u = np.clip(((tcp - pa) @ seg) / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(q))
    worst = float(np.max(np.linalg.norm(tcp - (pa + u[:, None] * seg), axis=1)))
    return worst + float(rho_tcp @ speed) * ds / 2


def line_deviation_m(kin, rho_tcp, qa, qb, pa, pb) -> float:
    """The bound along the joint line qa-qb (parameter s in [0, 1] of eq. 10)."""
    s = np.linspace(0.0, 1.0, _GRID + 1)
    return deviation_bound_m(kin, rho_tcp, qa + s[:, None] * (qb - qa), np.abs(qb - qa), 1.0 / _GRID, pa, pb)


def piece_deviation_m(kin, rho_tcp, piece: Piece, pa, pb) -> float:
    """The bound along a blend (or any piece of a blended path)."""
    s = np.linspace(piece.s0, piece.s1, _GRID + 1)
    q, _ = piece.at(s)
    speed = np.maximum(np.abs(piece.dq0), np.abs(piece.dq0 + piece.ddq * (piece.s1 - piece.s0)))
    return deviation_bound_m(kin, rho_tcp, q, speed, (piece.s1 - piece.s0) / _GRID, pa, pb)


@dataclass(frozen=True)
class Stretch:
    """A straight Cartesian stretch of a joined polygon: its waypoints `first`..`last` are joint
    lines whose TCP keeps within the tolerance of segment `from_m`-`to_m`; `grasp_m` is the end
    where the gripper acts (the approach's `to_m`, the retreat's `from_m`)."""

    first: int
    last: int
    from_m: np.ndarray
    to_m: np.ndarray
    grasp_m: np.ndarray


class StretchCorners:
    """`corner_ok(k, piece)` for daemon.core.smooth.blend_corners on a joined polygon: the
    stretch's promise kept by every blend in or at it; the largest deviation allowed is kept."""

    def __init__(self, kin, rho_tcp, stretch: Stretch, tolerance_m: float, straight_m: float):
        self.kin, self.rho_tcp, self.stretch = kin, rho_tcp, stretch
        self.tolerance_m, self.straight_m = tolerance_m, straight_m
        self.max_deviation_m = 0.0

    def __call__(self, k: int, piece: Piece) -> bool:
        st = self.stretch
        if k < st.first or k > st.last:
            return True  # outside the stretch: the collision certificate alone
        if st.first < k < st.last:
            dev = piece_deviation_m(self.kin, self.rho_tcp, piece, st.from_m, st.to_m)
            if dev > self.tolerance_m:
                return False
            self.max_deviation_m = max(self.max_deviation_m, dev)
            return True
        # Where the stretch meets the free motion: the blend's end inside the stretch (its start
        # when the stretch comes first) leaves straight_m of straight line to the grasp.
        inside = piece.s1 if k == st.first else piece.s0
        q, _ = piece.at(np.array([inside]))
        tcp, _ = self.kin.tcp(q)
        return float(np.linalg.norm(tcp[0] - st.grasp_m)) >= self.straight_m


def join(*polygons: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Polygons that meet end to start, as one (each junction once), and the index of each
    polygon's first waypoint in it."""
    out, starts = [np.atleast_2d(polygons[0])], [0]
    n = len(out[0])
    for poly in polygons[1:]:
        poly = np.atleast_2d(poly)
        if np.max(np.abs(poly[0] - out[-1][-1])) > 1e-9:
            raise ValueError("the polygons do not meet: a motion must start where the one before it ends")
        starts.append(n - 1)
        out.append(poly[1:])
        n += len(poly) - 1
    return np.vstack(out), starts
