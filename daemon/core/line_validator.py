"""Straight-line validity (the paper's eq. 10), proved rather than sampled.

The paper checks pi(lambda) = Theta^k + lambda (Theta^{k+1} - Theta^k), 0 <= lambda <= 1, by
linear interpolation. Here each line is certified free by conservative advancement: at a checked
point with distance d_c for constraint c, the bound of `daemon.core.robot.bounds` says d_c stays above
d_c - beta_c * (lambda' - lambda), where beta_c = rho[c] . |Theta^{k+1} - Theta^k|. So the line
is free with clearance >= margin/2 up to lambda + (d_c - margin/2) / beta_c, and the next check is
placed exactly there. Every checked point must keep the full margin, so each step is at least
(margin/2) / beta_c and the walk ends after at most 2 beta_c / margin steps.

Constraints are advanced lazily: a distance is recomputed only when its own certified interval
runs out, so a far obstacle costs one fcl call per line.

That walk is the `method="walk"`. The planner's hot path is `method="grid"` with the compiled
kernel (daemon.core.kernel): the same bound, applied to a whole line at once. Between two samples
l < r that keep the full margin, d_c >= max(d_c(l) - beta_c (x - l), d_c(r) - beta_c (r - x)),
whose minimum over [l, r] is (d_c(l) + d_c(r) - beta_c (r - l)) / 2: the interval is certified
(clearance >= margin/2) when that is at least margin/2 for every constraint. Five samples first
(one batched kernel call), then only the intervals that fail are halved, a level at a time. The
reference that re-certifies every returned path is the same grid with python-fcl's distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.collision import CollisionWorld, Contact

# When a point is evaluated, constraints whose certificate would run out within this many
# lambda of it are refreshed too (the capsules are already placed there, so it is cheap). It must
# exceed one grid step so that the constraint that set the step is always refreshed.
_REFRESH_AHEAD = 0.02
# Capsule poses are computed for this many equal steps of lambda in one vectorised forward
# kinematics call; the walk evaluates at the last grid point inside the certified interval, and
# computes an exact off-grid pose only when no grid point is left inside it.
_GRID_STEPS = 64
assert _REFRESH_AHEAD > 1.0 / _GRID_STEPS
# The kernel's batched check: a first grid of this many intervals, then halving where needed,
# down to this width of lambda (below it a line that still does not certify counts as blocked).
_COARSE = 4
_MIN_STEP = 1.0 / 4096


@dataclass(frozen=True)
class SegmentCheck:
    free: bool
    lambda_free: float  # [0, lambda_free] is certified clear by at least margin/2
    contact: Contact | None  # what blocked the line (None when free)
    lambda_contact: float  # where the blocking point was found (1.0 when free)
    evaluations: int  # configurations at which distances were computed


class MotionValidator:
    """Certifies straight joint-space lines against a CollisionWorld."""

    def __init__(self, world: CollisionWorld, engine: str = "kernel", method: str = "grid", tolerance_m: float = 0.0):
        """`engine`: the distances, "kernel" (daemon.core.kernel, batched and compiled: the
        planner's hot path) or "fcl" (python-fcl, the reference that re-certifies every path the
        planner returns). `method`: "grid" (the whole line's samples at once, halving where the
        certificate needs it) or "walk" (conservative advancement, fcl only: each step as long as
        the distances allow, every checked point keeping the full margin)."""
        if engine not in ("kernel", "fcl"):
            raise ValueError(f"engine: {engine!r} is not kernel or fcl")
        if method not in ("grid", "walk") or (method == "walk" and engine != "fcl"):
            raise ValueError(f"method: {method!r} with engine {engine!r} (grid, or walk with fcl)")
        self.engine, self.method = engine, method
        # A reference check against another engine's certificate allows for its own precision
        # (fcl's GJK: about a micrometre either way at the margin's edge).
        self._distances = world.kernel_distances if engine == "kernel" else world.distances_batch
        self.world = world
        self.profile = world.profile
        self.margin_m = world.margin_m - tolerance_m
        self.certified_m = world.margin_m / 2.0 - tolerance_m
        self._grid = np.linspace(0.0, 1.0, _GRID_STEPS + 1)
        self._all = np.arange(len(world.constraints))

    def is_state_valid(self, q_rad: np.ndarray) -> bool:
        return self.world.is_valid(q_rad)

    def check(self, qa_rad: np.ndarray, qb_rad: np.ndarray) -> SegmentCheck:
        """Walk from qa to qb; stop at the first point that breaks the margin.

        Both ends must be within the joint limits (then the whole line is, the box being convex).
        """
        qa = np.asarray(qa_rad, dtype=float)
        delta = np.asarray(qb_rad, dtype=float) - qa
        return self.check_curve(lambda lam: qa + np.asarray(lam, dtype=float)[..., None] * delta, np.abs(delta))

    def check_curve(self, points, speed: np.ndarray) -> SegmentCheck:
        """Walk any path q(lambda), lambda in [0, 1], along which joint j moves at most speed[j]
        per unit of lambda (a line: |delta|; a parabolic blend: its parameter length times its
        largest |q_j'|). The same certificate as for lines: distance c shrinks by at most
        rho[c] . speed per unit of lambda. `points(lams)` -> (len(lams), dof)."""
        if self.method == "grid":
            return self._check_batched(points, speed)
        return self._check_walk(points, speed)

    def _check_batched(self, points, speed: np.ndarray) -> SegmentCheck:
        """The certificate on an interval [l, r] whose end points keep the margin: every
        constraint c satisfies d_c(l) + d_c(r) - beta_c (r - l) >= 2 certified (both ends' bounds
        cross above half the margin). Checked for the whole line at once from a coarse grid; the
        intervals that fail it split in two, level by level (each level one batched kernel call);
        the first sample inside the margin blocks the line."""
        world = self.world
        beta = world.rho @ np.asarray(speed, dtype=float)
        need = 2.0 * self.certified_m
        lam = np.linspace(0.0, 1.0, _COARSE + 1)
        dist = self._distances(points(lam))
        evaluations = len(lam)
        left, right = np.arange(_COARSE), np.arange(1, _COARSE + 1)
        blocked_at = np.inf
        low = dist.min(axis=1) < self.margin_m if dist.size else np.zeros(len(lam), dtype=bool)
        if low.any():
            blocked_at = float(lam[np.argmax(low)])
        while True:
            keep = lam[right] <= blocked_at  # only what lies before the first blocked sample matters
            left, right = left[keep], right[keep]
            width = lam[right] - lam[left]
            slack = dist[left] + dist[right] - beta[None, :] * width[:, None]
            fail = (slack < need).any(axis=1) if slack.size else np.zeros(len(left), dtype=bool)
            if not fail.any():
                break
            left, right, width = left[fail], right[fail], width[fail]
            if width.min() < _MIN_STEP:  # cannot be certified: blocked at its start
                k = int(left[np.argmin(lam[left])])
                return SegmentCheck(False, float(lam[k]), self._closest(dist[k]), float(lam[k]), evaluations)
            mids = 0.5 * (lam[left] + lam[right])
            dm = self._distances(points(mids))
            evaluations += len(mids)
            new = np.arange(len(lam), len(lam) + len(mids))
            lam, dist = np.concatenate([lam, mids]), np.concatenate([dist, dm])
            low = dm.min(axis=1) < self.margin_m if dm.size else np.zeros(len(mids), dtype=bool)
            if low.any():
                blocked_at = min(blocked_at, float(mids[low].min()))
            left, right = np.concatenate([left, new]), np.concatenate([new, right])
        if np.isfinite(blocked_at):
            k = int(np.nonzero(lam == blocked_at)[0][0])
            before = float(lam[lam < blocked_at].max()) if np.any(lam < blocked_at) else 0.0
            return SegmentCheck(False, before, self._closest(dist[k]), blocked_at, evaluations)
        return SegmentCheck(True, 1.0, None, 1.0, evaluations)

    def _closest(self, d: np.ndarray):
        i = int(np.argmin(d))
        return self.world.describe(i, float(d[i]))

    def _check_walk(self, points, speed: np.ndarray) -> SegmentCheck:
        world = self.world
        beta = world.rho @ np.asarray(speed, dtype=float)
        rot, center = world.capsule_poses(points(self._grid))
        world.place_poses(rot[0], center[0])
        d = np.array(world.distances_at_placed(self._all))
        evaluations = 1
        worst = int(np.argmin(d)) if d.size else -1
        if d.size and d[worst] < self.margin_m:
            return SegmentCheck(False, 0.0, world.describe(worst, d[worst]), 0.0, evaluations)
        with np.errstate(divide="ignore"):
            end = np.where(beta > 0, (d - self.certified_m) / beta, np.inf)
        last = 0.0
        while True:
            reach = float(end.min()) if end.size else np.inf
            if reach >= 1.0:
                return SegmentCheck(True, 1.0, None, 1.0, evaluations)
            g = int(reach * _GRID_STEPS)
            on_grid = self._grid[g] > last
            lam = float(self._grid[g]) if on_grid else reach
            which = np.nonzero(end <= lam + _REFRESH_AHEAD)[0]
            if on_grid:
                world.place_poses(rot[g], center[g], world.capsules_of(which))
            else:
                world.place(points(np.array([lam]))[0])
            evaluations += 1
            fresh = np.array(world.distances_at_placed(which))
            if np.any(fresh < self.margin_m):
                j = int(np.argmin(fresh))
                return SegmentCheck(False, lam, world.describe(int(which[j]), fresh[j]), lam, evaluations)
            end[which] = lam + (fresh - self.certified_m) / beta[which]
            last = lam

    def check_piece(self, piece) -> SegmentCheck:
        """A piece of a blended path (daemon.core.smooth.Piece) on its parameter [s0, s1]."""
        length = piece.s1 - piece.s0
        speed = length * np.maximum(np.abs(piece.dq0), np.abs(piece.dq0 + piece.ddq * length))
        return self.check_curve(lambda lam: piece.at(piece.s0 + np.asarray(lam, dtype=float) * length)[0], speed)
