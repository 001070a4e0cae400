"""Generated greenhouse scenes: rows of plants in front of the robot, fruits among them.

Used by the benchmarks and the tests. Deterministic for a seed. A fruit is kept only when the
arm can reach it with the default approach (horizontal, away from the base) in at least one
collision-free configuration, so every generated query has a valid start and goal.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np

from daemon.core.scene import Box, Drop, Fruit, Prism, Scene
from mk2spec.errors import UnreachableError
from mk2spec.robot.profile import RobotProfile


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, points))

    def half(seq):
        out: list[tuple[float, float]] = []
        for p in seq:
            while (
                len(out) >= 2
                and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0]))
                <= 1e-9
            ):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def _plant(rng: np.random.Generator, name: str, cx: float, cy: float, radius: float) -> Prism:
    angles = np.sort(rng.uniform(0, 2 * math.pi, 9))
    r = radius * rng.uniform(0.8, 1.0, angles.size)
    ring = _hull(np.column_stack([cx + r * np.cos(angles), cy + r * np.sin(angles)]))
    ring = np.round(ring, 4)
    return Prism(name, tuple((float(x), float(y)) for x, y in ring), -0.90, float(rng.uniform(0.8, 1.4)))


def _distance_to_polygon(p: np.ndarray, ring: np.ndarray) -> float:
    a, b = ring, np.roll(ring, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


def greenhouse_scene(seed: int, profile: RobotProfile | None = None) -> Scene:
    """A row of 2-4 plants 0.55-0.9 m in front of the robot, plus a second row behind it, fruits
    on the plants' robot-facing sides and in the gaps. Reachability is checked with `profile`
    (the default MK2 when None)."""
    from daemon.core.collision import CollisionWorld
    from mk2spec.robot.kinematics import PickerIk
    from mk2spec.robot.profile import default_profile

    profile = profile or default_profile()
    rng = np.random.default_rng(seed)
    plants: list[Prism] = []
    n = int(rng.integers(2, 5))
    row_x = float(rng.uniform(0.62, 0.78))
    y = -float(rng.uniform(0.35, 0.6))
    for i in range(n):
        radius = float(rng.uniform(0.08, 0.16))
        y += radius
        plants.append(_plant(rng, f"plant-{i + 1}", row_x + rng.uniform(-0.05, 0.05), y, radius))
        y += radius + float(rng.uniform(0.12, 0.25))
    for i in range(int(rng.integers(1, 4))):  # the next row, behind: mostly out of reach
        plants.append(
            _plant(
                rng,
                f"back-{i + 1}",
                row_x + rng.uniform(0.45, 0.6),
                rng.uniform(-0.6, 0.6),
                float(rng.uniform(0.1, 0.2)),
            )
        )
    boxes = (Box("cart", (-0.10, 0.0, -0.65), (0.80, 0.60, 0.50)), Box("floor", (0.5, 0.0, -0.95), (3.0, 3.0, 0.10)))
    while True:  # push the rows away until the robot's home pose is clear of them
        base = Scene(f"greenhouse-{seed}", tuple(plants), boxes, ())
        world = CollisionWorld(profile, base)
        if world.contact(profile.home_rad) is None and min(world.distances(profile.home_rad)) > 0.05:
            break
        plants = [_shifted(p, 0.03) for p in plants]
    ik = PickerIk(world.kin)
    fruits: list[Fruit] = []
    front = [p for p in plants if p.name.startswith("plant")]
    spots = []
    for p in front:  # on the robot-facing side of each plant
        ring = np.array(p.polygon_m)
        c = ring.mean(axis=0)
        for _ in range(2):
            ang = math.atan2(-c[1], -c[0]) + rng.uniform(-0.6, 0.6)
            direction = np.array([math.cos(ang), math.sin(ang)])
            # walk out from the centre until 5-8 cm clear of the plant
            clear = rng.uniform(0.05, 0.08)
            for s in np.linspace(0.0, 0.5, 101):
                q = c + s * direction
                if _distance_to_polygon(q[None], ring) >= clear and not _inside(q, ring):
                    spots.append(q)
                    break
    for a, b in pairwise(front):  # in the gaps between neighbours
        ca, cb = np.array(a.polygon_m).mean(axis=0), np.array(b.polygon_m).mean(axis=0)
        spots.append((ca + cb) / 2 + np.array([rng.uniform(-0.12, 0.0), 0.0]))
    for xy in spots:
        pos = (float(xy[0]), float(xy[1]), float(rng.uniform(-0.35, 0.2)))
        try:
            sols = ik.solve(pos)
        except UnreachableError:
            continue
        if any(world.contact(s.q_rad) is None for s in sols):
            fruits.append(Fruit(f"fruit-{len(fruits) + 1}", tuple(round(v, 4) for v in pos)))
    return Scene(base.name, base.prisms, base.boxes, tuple(fruits))


def _shifted(p: Prism, dx_m: float) -> Prism:
    return Prism(p.name, tuple((round(x + dx_m, 4), y) for x, y in p.polygon_m), p.z_min_m, p.z_max_m)


def _inside(p: np.ndarray, ring: np.ndarray) -> bool:
    edges = np.roll(ring, -1, axis=0) - ring
    rel = p - ring
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0))


CRATE = Box("crate", (0.0, -0.45, -0.47), (0.32, 0.22, 0.26))
DROP = Drop((0.0, -0.40, -0.20))


def plant_scene(seed: int, profile: RobotProfile | None = None, min_fruits: int = 4, max_fruits: int = 8) -> Scene:
    """A greenhouse scene for the pick cycle: min_fruits to max_fruits fruits that can each be
    grasped from the standoff on their own (neighbours may still be in each other's way), and the
    default scene's crate with its drop pose beside the cart. Seeds whose scene has too few
    fruits are skipped deterministically (seed, seed + 1000, ...)."""
    from daemon.core.cycle import CyclePlanner
    from mk2spec.errors import PickdError
    from mk2spec.robot.profile import default_profile

    profile = profile or default_profile()
    for attempt in range(50):
        s = greenhouse_scene(seed + 1000 * attempt, profile)
        alone = CyclePlanner(profile, Scene(s.name, s.prisms, (*s.boxes, CRATE), s.fruits, drop=DROP))
        kept: list[Fruit] = []  # no two fruits through each other (2 cm apart at least)
        for f in s.fruits:
            p = np.array(f.position_m)
            if any(np.linalg.norm(p - np.array(k.position_m)) < f.radius_m + k.radius_m + 0.02 for k in kept):
                continue
            try:
                alone.grasps(f, profile.home_rad, ())
            except PickdError:
                continue
            kept.append(f)
        if len(kept) >= min_fruits:
            return Scene(f"plant-{seed}", s.prisms, (*s.boxes, CRATE), tuple(kept[:max_fruits]), drop=DROP)
    raise ValueError(f"no scene with {min_fruits} fruits near seed {seed}")


def aisle_scene(seed: int, profile: RobotProfile | None = None) -> Scene:
    """A harder scene: the robot in an aisle, a row of 4-6 plants in front with narrow gaps, the
    aisle's side rows left and right, fruits in the gaps between the plants and deeper than the
    row's face. A fruit is kept only when it can be reached and the direct line from home to it
    is blocked (so every query needs a path around or between the plants)."""
    from daemon.core.collision import CollisionWorld
    from daemon.core.line_validator import MotionValidator
    from mk2spec.robot.kinematics import PickerIk
    from mk2spec.robot.profile import default_profile

    profile = profile or default_profile()
    rng = np.random.default_rng(10_000 + seed)
    front_x = float(rng.uniform(0.56, 0.66))
    plants: list[Prism] = []
    gaps: list[tuple[float, float]] = []
    y = -float(rng.uniform(0.55, 0.7))
    for i in range(int(rng.integers(4, 7))):
        radius = float(rng.uniform(0.07, 0.11))
        y += radius
        plants.append(_plant(rng, f"plant-{i + 1}", front_x + radius, y, radius))
        gap = float(rng.uniform(0.10, 0.16))
        gaps.append((y + radius + gap / 2, gap))
        y += radius + gap
    gaps = gaps[:-1]
    for side in (-1, 1):  # the aisle's side rows
        for i in range(2):
            plants.append(
                _plant(rng, f"side-{'lr'[side > 0]}{i + 1}", rng.uniform(0.05, 0.45), side * rng.uniform(0.6, 0.7), 0.1)
            )
    boxes = (Box("cart", (-0.10, 0.0, -0.65), (0.80, 0.60, 0.50)), Box("floor", (0.5, 0.0, -0.95), (3.0, 3.0, 0.10)))
    while True:
        base = Scene(f"aisle-{seed}", tuple(plants), boxes, ())
        world = CollisionWorld(profile, base)
        if world.contact(profile.home_rad) is None and min(world.distances(profile.home_rad)) > 0.05:
            break
        plants = [_shifted(p, 0.02) if p.name.startswith("plant") else p for p in plants]
    ik, validator = PickerIk(world.kin), MotionValidator(world)
    fruits: list[Fruit] = []
    for gy, _ in gaps:
        for _ in range(2):
            pos = (
                front_x + float(rng.uniform(0.02, 0.10)),
                gy + float(rng.uniform(-0.02, 0.02)),
                float(rng.uniform(-0.3, 0.3)),
            )
            try:
                sols = [s.q_rad for s in ik.solve(pos) if world.contact(s.q_rad) is None]
            except UnreachableError:
                continue
            if sols and not any(validator.check(profile.home_rad, q).free for q in sols):
                fruits.append(Fruit(f"fruit-{len(fruits) + 1}", tuple(round(v, 4) for v in pos)))
                break
    return Scene(base.name, base.prisms, base.boxes, tuple(fruits))
