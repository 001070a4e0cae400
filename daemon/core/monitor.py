"""The running motion against a changed scene (issue #31): the curves of its path still ahead,
and the first of them that no longer certifies.

What is checked are whole curves, as the planner certified them: every line of the planner's
polygon (eq. 10) from the one the arm is on, and the blends of a smooth path from the one on that
line on. A part of a line would not do: its ends are points of a certified line, which keep half
the margin but not necessarily the whole margin the certificate asks of every sample, so a part
can fail where its line passes. The price: an obstacle dropped onto the stretch of the current
line already behind the arm counts as ahead of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.collision import CollisionWorld, Contact
from daemon.core.line_validator import Curve, MotionValidator
from mk2spec.motion import Motion, MotionKind


@dataclass(frozen=True)
class Blocked:
    """Where the path ahead stopped certifying: which curve, what it touches."""

    curve: str  # "line 3", "the blend at via point 2"
    contact: Contact

    def describe(self) -> str:
        return f"{self.curve}: {self.contact.describe()}"


def current_line(motion: Motion, t_s: float) -> int:
    """The index of the polygon's line (waypoints k -> k + 1) the arm is on at t_s into the motion
    (the one it just ended while it settles at a via point)."""
    lines = len(motion.waypoints_rad) - 1
    if motion.kind is MotionKind.SMOOTH:
        seg = motion.segments[0]
        s = float(seg.timing.at(np.array([max(t_s, 0.0)]))[0][0])
        ends = np.cumsum(np.linalg.norm(np.diff(motion.waypoints_rad, axis=0), axis=1))
        k = int(np.searchsorted(ends, s, side="right"))
    else:
        k = int(np.searchsorted(motion.start_times_s, t_s, side="right")) - 1
    return min(max(k, 0), lines - 1)


def curves_ahead(motion: Motion, from_line: int = 0) -> list[tuple[str, Curve]]:
    """The polygon's lines from `from_line` on and, on a smooth path, the blends at the via points
    after the line's start (the blend at its start too: the arm may be in it)."""
    wp = motion.waypoints_rad
    out = [(f"line {k + 1}", Curve.line(wp[k], wp[k + 1])) for k in range(from_line, len(wp) - 1)]
    if motion.kind is MotionKind.SMOOTH:
        path = motion.segments[0].path
        blended = [k for k in range(1, len(wp) - 1) if path.radii[k] > 0]
        blends = [piece for piece in path.pieces if piece.blend]
        out += [
            (f"the blend at via point {k}", Curve.of_piece(b))
            for k, b in zip(blended, blends, strict=True)
            if k >= from_line
        ]
    return out


def first_blocked(validator: MotionValidator, curves: list[tuple[str, Curve]]) -> Blocked | None:
    """The first curve that does not certify in the validator's world (None: all of them do)."""
    for what, curve in curves:
        check = validator.check_curve(curve)
        if not check.free:
            return Blocked(what, check.contact)
    return None


def warm_up(profile) -> None:
    """The certificate's compiled kernel loaded (or compiled) in this process now: a scene that
    arrives while the arm moves is checked on its request's thread, and the kernel's first call in
    a process costs ~0.5 s here (numba's cache), forty times the stop's budget. A cloud's too: its
    voxels and field (daemon.core.occupancy's kernels, and an update's) for a scene.update's
    cloud, ~15 ms on their first use in a process."""
    from daemon.core.occupancy import occupancy_from_points, update_occupancy
    from daemon.core.scene import Scene

    points = np.array([[2.0, 2.0, 2.0], [2.02, 2.0, 2.0]])  # far from the arm
    cloud = update_occupancy(occupancy_from_points(points, 0.01, "warm-up"), points + [0.01, 0.0, 0.0])
    validator = MotionValidator(CollisionWorld(profile, Scene("warm-up", clouds=(cloud,))))
    validator.check_curve(Curve.line(profile.home_rad, profile.home_rad))
