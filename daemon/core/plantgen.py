"""Generated plants of stems and leaves (issue #31): what the simulated depth camera renders
(firmware_sim/camera.py), so that plans are made on clouds no one typed and checked against the
geometry the camera saw.

A tomato plant here: a main stem (a hexagonal tube, 8 mm in radius) from below the cart's deck to
above the arm, side shoots every 12-20 cm, alternately to either side and tilted up, each ending
in a leaf (an ellipse of 8 corners, 10-18 cm long, 1 mm thick, tilted at random), and fruits
(spheres) hanging from the stem. Every stem, shoot and leaf is a convex extrusion
(daemon.core.scene.Extrusion): the camera renders their triangles, and a scene of them is the
plant's true geometry for the planner (the reference a plan on the camera's cloud is compared
with). Deterministic for a seed; metres, base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.core.meshes import solid_triangles, sphere_triangles
from daemon.core.scene import Extrusion, Fruit, Scene

STEM_RADIUS_M = 0.008
SHOOT_RADIUS_M = 0.004
LEAF_THICKNESS_M = 0.001


@dataclass(frozen=True)
class GeneratedPlant:
    name: str
    parts: tuple[Extrusion, ...]  # the stem, the shoots and the leaves
    fruits: tuple[Fruit, ...]

    @property
    def triangles_m(self) -> np.ndarray:
        """(T, 3, 3): the stems and leaves as the camera renders them."""
        return np.vstack([solid_triangles(p) for p in self.parts])

    def true_scene(self, name: str | None = None) -> Scene:
        """The plant as it is: its parts as obstacles, its fruits."""
        return Scene(name or self.name, fruits=self.fruits, extrusions=self.parts)

    def fruit_triangles_m(self) -> np.ndarray:
        """The fruits as the camera sees them (they occlude; their own points are not obstacles)."""
        parts = [sphere_triangles(f) for f in self.fruits]
        return np.vstack(parts) if parts else np.zeros((0, 3, 3))


def tube(name: str, a: np.ndarray, b: np.ndarray, radius_m: float, sides: int = 6) -> Extrusion:
    """A prism of `sides` sides around the segment a -> b."""
    axis = b - a
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    ang = 2 * math.pi * np.arange(sides) / sides
    ring = a + radius_m * (np.outer(np.cos(ang), x) + np.outer(np.sin(ang), y))  # counter-clockwise about z
    return _extrusion(name, ring, axis)


def leaf(name: str, base: np.ndarray, direction: np.ndarray, normal: np.ndarray, length_m: float) -> Extrusion:
    """An ellipse of 8 corners from `base` along `direction`, half as wide as long, facing
    `normal` (unit, across `direction`), LEAF_THICKNESS_M thick."""
    d = direction / np.linalg.norm(direction)
    w = np.cross(normal, d)
    w /= np.linalg.norm(w)
    centre = base + 0.5 * length_m * d
    ang = 2 * math.pi * np.arange(8) / 8
    rim = centre + 0.5 * length_m * (np.outer(np.cos(ang), d) + 0.5 * np.outer(np.sin(ang), w))  # about normal
    return _extrusion(name, rim - 0.5 * LEAF_THICKNESS_M * normal, LEAF_THICKNESS_M * normal)


def _extrusion(name: str, ring: np.ndarray, sweep: np.ndarray) -> Extrusion:
    return Extrusion(name, tuple(tuple(float(v) for v in p) for p in ring), tuple(float(v) for v in sweep))


def tomato_plant(seed: int, stem_xy_m: tuple[float, float], name: str = "plant", fruits: int = 3) -> GeneratedPlant:
    """One plant whose stem stands at stem_xy_m; its fruits hang on the side facing the base."""
    rng = np.random.default_rng(seed)
    sx, sy = stem_xy_m
    bottom, top = np.array([sx, sy, -0.5]), np.array([sx, sy, 0.9])
    parts = [tube(f"{name}-stem", bottom, top, STEM_RADIUS_M)]
    z, side = -0.3 + rng.uniform(0, 0.1), 1.0
    while z < 0.85:
        heading = rng.uniform(-0.6, 0.6) + (math.pi / 2 if side > 0 else -math.pi / 2)
        out = np.array([math.cos(heading), math.sin(heading), rng.uniform(0.3, 0.7)])
        out /= np.linalg.norm(out)
        a = np.array([sx, sy, z])
        b = a + rng.uniform(0.10, 0.20) * out
        k = len(parts) // 2 + 1
        parts.append(tube(f"{name}-shoot-{k}", a, b, SHOOT_RADIUS_M))
        normal = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), 1.0])
        normal -= normal @ out * out
        parts.append(leaf(f"{name}-leaf-{k}", b, out, normal / np.linalg.norm(normal), rng.uniform(0.10, 0.18)))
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
    return GeneratedPlant(name, tuple(parts), tuple(found))
