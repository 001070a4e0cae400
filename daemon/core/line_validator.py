"""Straight-line validity (the paper's eq. 10), proved rather than sampled.

The paper checks pi(lambda) = Theta^k + lambda (Theta^{k+1} - Theta^k), 0 <= lambda <= 1, by
linear interpolation. Here each line is certified free by conservative advancement: at a checked
point with distance d_c for constraint c, the bound of `mk2spec.robot.bounds` says d_c stays above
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
for c (clearance >= margin/2) when that is at least margin/2. Both ends first, then the
intervals where some constraint fails are halved, and only the constraints that failed are
evaluated at the midpoint (a far obstacle costs its two end samples); the kernel does this in
one compiled call per line (`KernelScene.certify`). The certificate is the samples and, per
constraint, those where it was evaluated: python-fcl re-checks that same certificate with its
own distances for every path the planner returns (`MotionValidator.confirm`). With python-fcl
alone (the bench's reference) the same halving runs a level at a time in numpy.

Lines and the parabolic blends of daemon.core.smooth are both `Curve`s: q(lambda) = c0 + c1
lambda + c2 lambda^2 with a bound on each joint's speed per unit of lambda.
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
# The grid check halves intervals down to this width of lambda (a line that still does not
# certify there counts as blocked at the interval's start).
_MIN_STEP = 1.0 / 4096
# A claimed distance is checked (MotionValidator.confirm) as "farther than the claim less this":
# fcl's collision at the boundary is about as precise as its distance (micrometres).
CLAIM_TOLERANCE_M = 2e-6


@dataclass(frozen=True)
class SegmentCheck:
    free: bool
    lambda_free: float  # [0, lambda_free] is certified clear by at least margin/2
    contact: Contact | None  # what blocked the line (None when free)
    lambda_contact: float  # where the blocking point was found (1.0 when free)
    evaluations: int  # configurations at which distances were computed


@dataclass(frozen=True)
class Curve:
    """q(lambda) = c0 + c1 lambda + c2 lambda^2, lambda in [0, 1], along which joint j moves at
    most speed[j] per unit of lambda (a line: |delta|; a parabolic blend: its parameter length
    times its largest |q_j'|)."""

    c0: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    speed: np.ndarray

    @classmethod
    def line(cls, qa_rad, qb_rad) -> Curve:
        qa = np.asarray(qa_rad, dtype=float)
        delta = np.asarray(qb_rad, dtype=float) - qa
        return cls(qa, delta, np.zeros_like(qa), np.abs(delta))

    @classmethod
    def of_piece(cls, piece) -> Curve:
        """A piece of a blended path (daemon.core.smooth.Piece) on its parameter [s0, s1]."""
        length = piece.s1 - piece.s0
        speed = length * np.maximum(np.abs(piece.dq0), np.abs(piece.dq0 + piece.ddq * length))
        return cls(piece.q0, piece.dq0 * length, 0.5 * piece.ddq * length * length, speed)

    def points(self, lam) -> np.ndarray:
        """(len(lam), dof) configurations."""
        lam = np.asarray(lam, dtype=float)[..., None]
        return self.c0 + lam * (self.c1 + lam * self.c2)


class MotionValidator:
    """Certifies straight joint-space lines against a CollisionWorld."""

    def __init__(
        self,
        world: CollisionWorld,
        engine: str = "kernel",
        method: str = "grid",
        tolerance_m: float = 0.0,
        margin_m: float | None = None,
    ):
        """`engine`: the distances, "kernel" (daemon.core.kernel, batched and compiled: the
        planner's hot path) or "fcl" (python-fcl, the reference that re-certifies every path the
        planner returns). `method`: "grid" (the whole line's samples at once, halving where the
        certificate needs it) or "walk" (conservative advancement, fcl only: each step as long as
        the distances allow, every checked point keeping the full margin). `margin_m`: the margin
        certified to, the world's by default (an escape from a start inside it is certified to
        the start's own clearance: daemon.core.escape)."""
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
        margin = world.margin_m if margin_m is None else float(margin_m)
        self.margin_m = margin - tolerance_m
        self.certified_m = margin / 2.0 - tolerance_m
        self._grid = np.linspace(0.0, 1.0, _GRID_STEPS + 1)
        self._all = np.arange(len(world.constraints))

    def is_state_valid(self, q_rad: np.ndarray) -> bool:
        """Within the joint limits and the full margin of everything (the kernel's lower bounds,
        or fcl's distances)."""
        if self.engine == "fcl":
            return self.world.is_valid(q_rad)
        q = np.asarray(q_rad, dtype=float)
        return bool(self.profile.within_limits(q)) and self.keeps_margin(q)

    def keeps_margin(self, q_rad: np.ndarray) -> bool:
        """Every distance at least the margin (the kernel's lower bounds: when they keep it, the
        true distances do; when they do not, ask fcl before calling the configuration blocked)."""
        d = self.world.kernel_distances(np.asarray(q_rad, dtype=float)[None])
        return bool(d.size == 0 or d.min() >= self.margin_m)

    def check(self, qa_rad: np.ndarray, qb_rad: np.ndarray) -> SegmentCheck:
        """Certify the line from qa to qb; stop at the first point that breaks the margin.

        Both ends must be within the joint limits (then the whole line is, the box being convex).
        """
        return self.check_curve(Curve.line(qa_rad, qb_rad))

    def check_piece(self, piece) -> SegmentCheck:
        """A piece of a blended path (daemon.core.smooth.Piece)."""
        return self.check_curve(Curve.of_piece(piece))

    def check_curve(self, curve: Curve) -> SegmentCheck:
        """The same certificate as for lines on any curve of bounded joint speed: distance c
        shrinks by at most rho[c] . speed per unit of lambda."""
        if self.engine == "kernel":
            return self._kernel_check(curve, early=False)[0]
        if self.method == "grid":
            return self._check_batched(curve.points, curve.speed)
        return self._check_walk(curve.points, curve.speed)

    def is_free(self, qa_rad: np.ndarray, qb_rad: np.ndarray) -> bool:
        """Whether the line certifies; a blocked one is answered at its first conflict found
        (no search for how far it is free: SEARCH, shortcuts and blends need only the verdict)."""
        return self.curve_is_free(Curve.line(qa_rad, qb_rad))

    def curve_is_free(self, curve: Curve) -> bool:
        if self.engine != "kernel":
            return self.check_curve(curve).free
        return self._kernel_check(curve, early=True)[0].free

    def certificate(self, curve: Curve) -> tuple[SegmentCheck, np.ndarray, np.ndarray]:
        """The kernel's check and its certificate: the samples (lambda) and, per sample, the
        constraints evaluated there (daemon.core.kernel._certify), copied out of its buffers."""
        if self.engine != "kernel":
            raise ValueError("certificate: the kernel engine's (fcl checks certificates: confirm)")
        check, lams, used = self._kernel_check(curve, early=False)
        return check, lams.copy(), used.copy()

    def claimed_certificate(self, curve: Curve) -> tuple[SegmentCheck, np.ndarray, np.ndarray, np.ndarray]:
        """`certificate` and the distance the kernel read at each (sample, constraint) it used:
        what `confirm` may check as a yes or no (fcl's collision of the swollen capsule) instead
        of reading fcl's own distance, where that is dear (a cloud's OcTree)."""
        check, lams, used = self.certificate(curve)
        return check, lams, used, self.world.kernel.last_distances(len(lams)).copy()

    def _kernel_check(self, curve: Curve, early: bool) -> tuple[SegmentCheck, np.ndarray, np.ndarray]:
        """The compiled certificate; lams and used are views the next call overwrites."""
        beta = self.world.rho @ np.asarray(curve.speed, dtype=float)
        free, lam_free, lam_contact, worst, dist, lams, used, _ = self.world.kernel.certify(
            curve.c0, curve.c1, curve.c2, beta, self.margin_m, 2.0 * self.certified_m, _MIN_STEP, early
        )
        contact = None if free else self.world.describe(int(worst), float(dist))
        check = SegmentCheck(bool(free), float(lam_free), contact, float(lam_contact), len(lams))
        return check, lams, used

    def confirm(
        self, curve: Curve, lams: np.ndarray, used: np.ndarray, claimed: np.ndarray | None = None
    ) -> SegmentCheck:
        """Check another engine's certificate of `curve` with this engine's distances: every
        evaluated (sample, constraint) keeps the margin, and for every constraint the intervals
        between consecutive samples where it was evaluated satisfy the bound. Only those
        distances are computed (the certificate's own, nothing more).

        `claimed` (the certificate's own distances, `claimed_certificate`): a cloud's constraint
        is then asked only whether fcl finds the capsule farther than claimed (less
        CLAIM_TOLERANCE_M) from the OcTree, by the collision of the capsule swollen by that much
        (`CollisionWorld.clear_at_placed`: a distance > t is exactly no contact of the capsule
        grown by t), and takes that as its distance; where fcl finds contact, its distance. The
        same claims are checked; an OcTree's distance query costs ~0.5 ms, its collision far less."""
        world = self.world
        order = np.argsort(lams, kind="stable")
        lams, used = lams[order], used[order]
        if claimed is not None:  # (where a constraint was not used there, the buffer's leftovers: 0)
            claimed = np.where(used, claimed[order], 0.0) - CLAIM_TOLERANCE_M
        if len(lams) < 2 or lams[0] != 0.0 or lams[-1] != 1.0 or not (used[0].all() and used[-1].all()):
            raise ValueError("confirm: a certificate starts and ends with every constraint evaluated")
        rot, center = world.capsule_poses(curve.points(lams))
        dist = np.full(used.shape, np.inf)
        for k in range(len(lams)):
            which = np.nonzero(used[k])[0]
            world.place_poses(rot[k], center[k], world.capsules_of(which))
            if claimed is not None:
                asked = which[world.cloud_constraints[which] & (claimed[k, which] > 0.0)]
                clear = np.array(world.clear_at_placed(asked, claimed[k, asked]), dtype=bool)
                dist[k, asked[clear]] = claimed[k, asked[clear]]
                which = np.setdiff1d(which, asked[clear], assume_unique=True)
            dist[k, which] = world.distances_at_placed(which)
        low = used & (dist < self.margin_m)
        if low.any():
            k, c = np.argwhere(low)[0]
            return SegmentCheck(
                False, float(lams[max(k - 1, 0)]), world.describe(int(c), dist[k, c]), float(lams[k]), len(lams)
            )
        # The previous sample where each constraint was evaluated (forward fill of the indices).
        index = np.where(used, np.arange(len(lams))[:, None], -1)
        prev = np.maximum.accumulate(index, axis=0)[:-1]  # prev[k - 1]: last sample <= k - 1
        rows, cols = np.nonzero(used[1:])
        k, p = rows + 1, prev[rows, cols]
        beta = world.rho @ np.asarray(curve.speed, dtype=float)
        slack = dist[k, cols] + dist[p, cols] - beta[cols] * (lams[k] - lams[p])
        bad = slack < 2.0 * self.certified_m
        if bad.any():
            j = int(np.argmax(bad))
            c = int(cols[j])
            return SegmentCheck(
                False, float(lams[p[j]]), world.describe(c, dist[p[j], c]), float(lams[p[j]]), len(lams)
            )
        return SegmentCheck(True, 1.0, None, 1.0, len(lams))

    def _check_batched(self, points, speed: np.ndarray) -> SegmentCheck:
        """The kernel's certificate (daemon.core.kernel._certify) a level at a time: from the
        two ends, the intervals where some constraint fails split in two (each level one batch
        of distances), a constraint certified on an interval is done inside it (its distances at
        later samples are not looked at); the first sample inside the margin for a constraint
        still open blocks the curve."""
        world = self.world
        beta = world.rho @ np.asarray(speed, dtype=float)
        need = 2.0 * self.certified_m
        lam = np.array([0.0, 1.0])
        dist = self._distances(points(lam))
        evaluations = 2
        if dist.size and dist[0].min() < self.margin_m:
            return SegmentCheck(False, 0.0, self._closest(dist[0]), 0.0, evaluations)
        left, right = np.array([0]), np.array([1])
        active = np.ones((1, dist.shape[1]), dtype=bool)
        blocked_at = 1.0 if dist.size and dist[1].min() < self.margin_m else np.inf
        block_d = dist[1]
        while True:
            keep = lam[right] <= blocked_at  # only what lies before the first blocked sample matters
            left, right, active = left[keep], right[keep], active[keep]
            width = lam[right] - lam[left]
            slack = dist[left] + dist[right] - beta[None, :] * width[:, None]
            active &= slack < need
            fail = active.any(axis=1)
            if not fail.any():
                break
            left, right, width, active = left[fail], right[fail], width[fail], active[fail]
            if 0.5 * width.min() < _MIN_STEP:  # cannot be certified: blocked at its start
                j = int(np.argmin(lam[left]))
                k = int(left[j])
                return SegmentCheck(
                    False,
                    float(lam[k]),
                    self._closest(np.where(active[j], dist[k], np.inf)),
                    float(lam[k]),
                    evaluations,
                )
            mids = 0.5 * (lam[left] + lam[right])
            dm = self._distances(points(mids))
            evaluations += len(mids)
            low = (active & (dm < self.margin_m)).any(axis=1)
            if low.any():
                j = int(np.argmin(np.where(low, mids, np.inf)))
                if mids[j] < blocked_at:
                    blocked_at, block_d = float(mids[j]), np.where(active[j], dm[j], np.inf)
            new = np.arange(len(lam), len(lam) + len(mids))
            lam, dist = np.concatenate([lam, mids]), np.concatenate([dist, dm])
            left, right = np.concatenate([left, new]), np.concatenate([new, right])
            active = np.concatenate([active, active])
        if np.isfinite(blocked_at):
            before = float(lam[lam < blocked_at].max())
            return SegmentCheck(False, before, self._closest(block_d), blocked_at, evaluations)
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
