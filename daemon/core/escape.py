"""A start inside the margin plans out (MoveIt's FixStartStateCollision, certified; issue #31).

An arm stopped 4 mm from a leaf (a scene that changed, a cloud's new frame, a plant that grew)
is inside the 10 mm margin but in contact with nothing. Refusing every plan from there leaves it
unable to move at all. Instead the motion starts with an escape: one straight joint-space line
from the start to a configuration that keeps the full margin, certified (eq. 10's certificate,
daemon.core.line_validator) to the start's own clearance c: every sample of the certificate keeps
c, and every point between samples c / 2, as every line keeps the margin and its half. Then the
motion proper, from the escape's end, with the full margin.

The escape's end is searched for along the direction in which the nearest constraint's distance
grows fastest (its gradient in joint space, by differences), then along random directions, each
at growing steps; the first end that keeps the margin and whose line certifies is taken. A
start in contact (fcl's distance <= 0) or outside the joint limits stays refused, as does one
with no escape within MAX_ESCAPE_RAD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.collision import CollisionWorld
from daemon.core.line_validator import Curve, MotionValidator
from mk2spec.errors import InvalidConfigurationError

ESCAPE_STEPS_RAD = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4)
MAX_ESCAPE_RAD = ESCAPE_STEPS_RAD[-1]
RANDOM_DIRECTIONS = 64
# A start closer than this to anything is refused: its certificate's half-clearance would be
# below fcl's own precision.
MIN_CLEARANCE_M = 1e-4


@dataclass(frozen=True)
class Escape:
    end_rad: np.ndarray  # where the escape line ends: the full margin kept there
    clearance_m: float  # the start's clearance (the kernel's), the margin the line is certified to
    nearest: str  # what the start is inside the margin of (Contact.describe)


def find_escape(world: CollisionWorld, validator: MotionValidator, start_rad: np.ndarray) -> Escape | None:
    """None when the start keeps the margin; else the escape (InvalidConfigurationError when the
    start is outside the limits, in contact, or has no escape)."""
    q = np.asarray(start_rad, dtype=float)
    if not world.profile.within_limits(q):
        world.require_valid(q, "start")  # raises, naming the joint and its limit
    if validator.keeps_margin(q):
        return None
    d = world.kernel_distances(q[None])[0]
    worst = int(np.argmin(d))
    clearance = float(d[worst]) * (1.0 - 1e-9)
    nearest = world.describe(worst, float(d[worst])).describe()
    if float(world.distances(q).min()) <= 0.0 or clearance < MIN_CLEARANCE_M:
        world.require_valid(q, "start")  # raises: in contact
        raise InvalidConfigurationError(f"start: {nearest}; closer than {MIN_CLEARANCE_M * 1e3:.1f} mm: no escape")
    escaping = MotionValidator(world, margin_m=clearance)
    lo, hi = world.profile.position_min_rad, world.profile.position_max_rad
    for direction in _directions(world, q, worst, d[worst]):
        for step in ESCAPE_STEPS_RAD:
            end = np.clip(q + step * direction, lo, hi)
            if validator.keeps_margin(end) and escaping.curve_is_free(Curve.line(q, end)):
                return Escape(end, clearance, nearest)
    deg = ", ".join(f"{v:.2f}" for v in np.degrees(q))
    raise InvalidConfigurationError(
        f"start [{deg}] deg: {nearest}, and no line of up to {MAX_ESCAPE_RAD} rad leads out of the margin"
    )


def _directions(world: CollisionWorld, q: np.ndarray, worst: int, d_worst: float):
    """Unit joint-space directions: the worst constraint's distance gradient first, then random
    ones (a fixed seed: the same start escapes the same way)."""
    h = 1e-5
    probes = q + h * np.eye(len(q))
    grad = (world.kernel_distances(probes)[:, worst] - d_worst) / h
    if np.linalg.norm(grad) > 1e-9:
        yield grad / np.linalg.norm(grad)
    rng = np.random.default_rng(0)
    for _ in range(RANDOM_DIRECTIONS):
        u = rng.normal(size=len(q))
        yield u / np.linalg.norm(u)
