"""Generated plants of stems and leaves, as triangles (issue #31): what the simulated depth camera
renders (firmware_sim/camera.py), so that plans are made on clouds no one typed and checked
against the geometry the camera saw.

A tomato plant here: a main stem (a hexagonal tube, 8 mm in radius) from below the cart's deck to
above the arm, side shoots every 12-20 cm, alternately to either side and tilted up, each ending
in a leaf (a flat ellipse of 8 triangles, 10-18 cm long, tilted at random), and fruits (spheres)
hanging from the stem. Deterministic for a seed; metres, base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.core.meshes import sphere_triangles
from daemon.core.scene import Fruit

STEM_RADIUS_M = 0.008
SHOOT_RADIUS_M = 0.004


@dataclass(frozen=True)
class GeneratedPlant:
    name: str
    triangles_m: np.ndarray  # (T, 3, 3): stems and leaves
    fruits: tuple[Fruit, ...]

    def fruit_triangles_m(self) -> np.ndarray:
        """The fruits as the camera sees them (they occlude; their own points are not obstacles)."""
        parts = [sphere_triangles(f) for f in self.fruits]
        return np.vstack(parts) if parts else np.zeros((0, 3, 3))


def tube_triangles(a: np.ndarray, b: np.ndarray, radius_m: float, sides: int = 6) -> np.ndarray:
    """A closed prism of `sides` sides around the segment a -> b."""
    axis = b - a
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    ang = 2 * math.pi * np.arange(sides) / sides
    ring = radius_m * (np.outer(np.cos(ang), x) + np.outer(np.sin(ang), y))
    lo, hi = a + ring, b + ring
    tris = []
    for i in range(sides):
        j = (i + 1) % sides
        tris += [[lo[i], lo[j], hi[j]], [lo[i], hi[j], hi[i]]]
    tris += [[a, lo[j], lo[i]] for i, j in ((i, (i + 1) % sides) for i in range(sides))]
    tris += [[b, hi[i], hi[j]] for i, j in ((i, (i + 1) % sides) for i in range(sides))]
    return np.array(tris)


def leaf_triangles(base: np.ndarray, direction: np.ndarray, normal: np.ndarray, length_m: float) -> np.ndarray:
    """A flat ellipse from `base` along `direction`, half as wide as long, facing `normal`."""
    d = direction / np.linalg.norm(direction)
    w = np.cross(normal, d)
    w /= np.linalg.norm(w)
    centre = base + 0.5 * length_m * d
    ang = 2 * math.pi * np.arange(8) / 8
    rim = centre + 0.5 * length_m * (np.outer(np.cos(ang), d) + 0.5 * np.outer(np.sin(ang), w))
    return np.array([[centre, rim[i], rim[(i + 1) % 8]] for i in range(8)])


def tomato_plant(seed: int, stem_xy_m: tuple[float, float], name: str = "plant", fruits: int = 3) -> GeneratedPlant:
    """One plant whose stem stands at stem_xy_m; its fruits hang on the side facing the base."""
    rng = np.random.default_rng(seed)
    sx, sy = stem_xy_m
    bottom, top = np.array([sx, sy, -0.5]), np.array([sx, sy, 0.9])
    tris = [tube_triangles(bottom, top, STEM_RADIUS_M)]
    z, side = -0.3 + rng.uniform(0, 0.1), 1.0
    while z < 0.85:
        heading = rng.uniform(-0.6, 0.6) + (math.pi / 2 if side > 0 else -math.pi / 2)
        out = np.array([math.cos(heading), math.sin(heading), rng.uniform(0.3, 0.7)])
        out /= np.linalg.norm(out)
        a = np.array([sx, sy, z])
        b = a + rng.uniform(0.10, 0.20) * out
        tris.append(tube_triangles(a, b, SHOOT_RADIUS_M))
        normal = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), 1.0])
        normal -= normal @ out * out
        tris.append(leaf_triangles(b, out, normal / np.linalg.norm(normal), rng.uniform(0.10, 0.18)))
        z += rng.uniform(0.12, 0.20)
        side = -side
    toward = -np.array([sx, sy]) / math.hypot(sx, sy)  # from the stem toward the base
    found: list[Fruit] = []
    for _ in range(20 * fruits):  # fruits 2 cm apart at least
        if len(found) == fruits:
            break
        r = rng.uniform(0.030, 0.038)
        off = STEM_RADIUS_M + r + 0.05  # on a truss, 5 cm out from the stem
        ang = rng.uniform(-0.5, 0.5)
        c, s = math.cos(ang), math.sin(ang)
        d = np.array([c * toward[0] - s * toward[1], s * toward[0] + c * toward[1]])
        pos = np.array([sx + off * d[0], sy + off * d[1], rng.uniform(0.05, 0.25)])
        if any(np.linalg.norm(pos - np.array(f.position_m)) < r + f.radius_m + 0.02 for f in found):
            continue
        found.append(Fruit(f"{name}-fruit-{len(found) + 1}", tuple(float(v) for v in pos), float(r)))
    return GeneratedPlant(name, np.vstack(tris), tuple(found))
