"""Straight-line validity (the paper's eq. 10), proved rather than sampled.

The paper checks pi(lambda) = Theta^k + lambda (Theta^{k+1} - Theta^k), 0 <= lambda <= 1, by
linear interpolation. Here each line is certified free by conservative advancement: at a checked
point with distance d_c for constraint c, the bound of `daemon.robot.bounds` says d_c stays above
d_c - beta_c * (lambda' - lambda), where beta_c = rho[c] . |Theta^{k+1} - Theta^k|. So the line
is free with clearance >= margin/2 up to lambda + (d_c - margin/2) / beta_c, and the next check is
placed exactly there. Every checked point must keep the full margin, so each step is at least
(margin/2) / beta_c and the walk ends after at most 2 beta_c / margin steps.

Constraints are advanced lazily: a distance is recomputed only when its own certified interval
runs out, so a far obstacle costs one fcl call per line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.collision import CollisionWorld, Contact

# When a point is evaluated, constraints whose certificate would run out within this many
# lambda of it are refreshed too (the capsules are already placed there, so it is cheap).
_REFRESH_AHEAD = 0.05


@dataclass(frozen=True)
class SegmentCheck:
    free: bool
    lambda_free: float  # [0, lambda_free] is certified clear by at least margin/2
    contact: Contact | None  # what blocked the line (None when free)
    lambda_contact: float  # where the blocking point was found (1.0 when free)
    evaluations: int  # configurations at which distances were computed


class MotionValidator:
    """Certifies straight joint-space lines against a CollisionWorld."""

    def __init__(self, world: CollisionWorld):
        self.world = world
        self.profile = world.profile
        self.margin_m = world.margin_m
        self.certified_m = world.margin_m / 2.0

    def is_state_valid(self, q_rad: np.ndarray) -> bool:
        return self.world.is_valid(q_rad)

    def check(self, qa_rad: np.ndarray, qb_rad: np.ndarray, start_distances: np.ndarray | None = None) -> SegmentCheck:
        """Walk from qa to qb; stop at the first point that breaks the margin.

        Both ends must be within the joint limits (then the whole line is, the box being convex);
        qa must be valid. `start_distances` may pass the distances at qa when the caller has them.
        """
        world = self.world
        qa = np.asarray(qa_rad, dtype=float)
        delta = np.asarray(qb_rad, dtype=float) - qa
        beta = world.rho @ np.abs(delta)
        d = world.distances(qa) if start_distances is None else np.array(start_distances, dtype=float)
        evaluations = 1 if start_distances is None else 0
        worst = int(np.argmin(d)) if d.size else -1
        if d.size and d[worst] < self.margin_m:
            return SegmentCheck(False, 0.0, world.describe(worst, d[worst]), 0.0, evaluations)
        with np.errstate(divide="ignore"):
            end = np.where(beta > 0, (d - self.certified_m) / beta, np.inf)
        while True:
            lam = float(end.min()) if end.size else np.inf
            if lam >= 1.0:
                return SegmentCheck(True, 1.0, None, 1.0, evaluations)
            which = np.nonzero(end <= lam + _REFRESH_AHEAD)[0]
            world.place(qa + lam * delta)
            evaluations += 1
            fresh = np.array(world.distances_at_placed(which))
            bad = fresh < self.margin_m
            if bad.any():
                j = int(np.argmin(fresh))
                return SegmentCheck(False, lam, world.describe(int(which[j]), fresh[j]), lam, evaluations)
            end[which] = lam + (fresh - self.certified_m) / beta[which]
