"""A scene's geometry as triangles (T, 3, 3), metres, base frame: what a simulated camera renders
(firmware_sim/camera.py) and what a path is checked against as the truth (fcl's BVH of them).

Prisms, extrusions and boxes exactly (their faces split into triangles), fruits as icospheres (their
vertices on the sphere: the mesh lies inside it, never farther out)."""

from __future__ import annotations

import math

import fcl
import numpy as np

from daemon.core.scene import Box, Extrusion, Fruit, Prism, Scene
from daemon.core.swept import swept_triangles


def solid_triangles(p: Prism | Extrusion) -> np.ndarray:
    """A prism or an extrusion, its faces as fans counter-clockwise seen from outside."""
    return swept_triangles(p.ring_m(), p.sweep_vector_m())


def box_triangles(b: Box) -> np.ndarray:
    c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    half = 0.5 * np.asarray(b.size_m, dtype=float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    v = corners @ rot.T + np.asarray(b.center_m, dtype=float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([t for a, b_, c_, d in quads for t in ([v[a], v[b_], v[c_]], [v[a], v[c_], v[d]])])


def _icosphere(subdivisions: int) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t)]
    verts += [(0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    v = [np.array(p, dtype=float) / np.linalg.norm(p) for p in verts]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2)]
    faces += [(10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5)]
    faces += [(2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        mids: dict[tuple[int, int], int] = {}
        faces = [f for a, b, c in faces for f in _split(v, mids, a, b, c)]
    return np.array(v), faces


def _split(v: list, mids: dict, a: int, b: int, c: int) -> tuple[tuple[int, int, int], ...]:
    """A triangle in four, its edges' midpoints pushed out to the unit sphere (shared by index)."""

    def mid(i: int, j: int) -> int:
        key = (min(i, j), max(i, j))
        if key not in mids:
            m = v[i] + v[j]
            v.append(m / np.linalg.norm(m))
            mids[key] = len(v) - 1
        return mids[key]

    ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
    return (a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)


_UNIT_SPHERE = _icosphere(2)


def sphere_triangles(f: Fruit) -> np.ndarray:
    v, faces = _UNIT_SPHERE
    pts = v * f.radius_m + np.asarray(f.position_m, dtype=float)
    return pts[np.array(faces)]


def scene_triangles(scene: Scene, fruits: bool = True) -> np.ndarray:
    """Every prism, extrusion, box (and fruit) of the scene as triangles."""
    parts = [solid_triangles(p) for p in scene.solids] + [box_triangles(b) for b in scene.boxes]
    if fruits:
        parts += [sphere_triangles(f) for f in scene.fruits]
    return np.vstack(parts) if parts else np.zeros((0, 3, 3))


def mesh_object(triangles_m: np.ndarray):
    """The triangles as one fcl collision object (a BVH): the truth a path is checked against."""
    verts = np.asarray(triangles_m, dtype=float).reshape(-1, 3)
    mesh = fcl.BVHModel()
    mesh.beginModel(len(verts), len(verts) // 3)
    mesh.addSubModel(verts, np.arange(len(verts)).reshape(-1, 3))
    mesh.endModel()
    return fcl.CollisionObject(mesh, fcl.Transform())


def mesh_clearance(world, mesh_obj, path_rad: np.ndarray, step_deg: float = 0.5) -> float:
    """The smallest distance (m; <= 0 in contact) from the arm's moving capsules to a mesh along a
    path of joint-space lines, sampled so that no joint moves more than step_deg between samples
    (fcl; `world` a CollisionWorld, for its kinematics and capsules)."""
    caps = world.profile.capsules
    objs = [
        fcl.CollisionObject(fcl.Capsule(c.radius_m, max(float(np.linalg.norm(c.to_m - c.from_m)), 1e-6))) for c in caps
    ]
    req, best = fcl.DistanceRequest(), math.inf
    for a, b in zip(path_rad[:-1], path_rad[1:], strict=True):
        n = max(2, int(math.ceil(np.max(np.abs(b - a)) / math.radians(step_deg))) + 1)
        rot, centre = world.capsule_poses(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        for k in range(n):
            for c, obj in enumerate(objs):
                if caps[c].frame == 0:
                    continue
                obj.setRotation(rot[k, c])
                obj.setTranslation(centre[k, c])
                best = min(best, fcl.distance(obj, mesh_obj, req, fcl.DistanceResult()))
    return best
