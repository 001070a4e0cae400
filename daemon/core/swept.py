"""Swept convex polygons: a planar convex ring swept along a vector, the one convex solid the
scene's plants are made of (a vertical prism, the paper's plant; a stem, shoot or leaf at any
angle, daemon.core.scene.Extrusion). Pure geometry on numpy arrays, in one place for the
planner's kernel (planes and edges), python-fcl (faces) and the meshes (triangles).

The ring is counter-clockwise about its plane's normal n, and the sweep s leaves through the top:
n . s > 0. Vertices: the ring (bottom) then the ring + s (top).
"""

from __future__ import annotations

import numpy as np


def swept_vertices(ring_m: np.ndarray, sweep_m: np.ndarray) -> np.ndarray:
    """(2n, 3): the bottom ring then the top ring."""
    ring = np.asarray(ring_m, dtype=float)
    return np.vstack([ring, ring + np.asarray(sweep_m, dtype=float)])


def swept_faces(n: int) -> list[list[int]]:
    """Vertex indices per face, counter-clockwise seen from outside: the bottom, the top, then the
    sides (quad i from ring edge i, i + 1)."""
    faces = [list(range(n - 1, -1, -1)), list(range(n, 2 * n))]
    faces += [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    return faces


def swept_edges(n: int) -> np.ndarray:
    """(3n, 2) vertex index pairs: the bottom ring, the top ring, the sweep's edges."""
    edges = [(i, (i + 1) % n) for i in range(n)] + [(n + i, n + (i + 1) % n) for i in range(n)]
    edges += [(i, n + i) for i in range(n)]
    return np.array(edges, dtype=np.int64)


def swept_planes(ring_m: np.ndarray, sweep_m: np.ndarray) -> np.ndarray:
    """(n + 2, 4) outward unit normals and offsets (n . x <= offset inside): bottom, top, sides."""
    ring = np.asarray(ring_m, dtype=float)
    sweep = np.asarray(sweep_m, dtype=float)
    normal = ring_normal(ring)
    planes = [np.append(-normal, -normal @ ring[0]), np.append(normal, normal @ (ring[0] + sweep))]
    for i in range(len(ring)):
        side = np.cross(ring[(i + 1) % len(ring)] - ring[i], sweep)  # outward for a ring CCW about n
        side /= np.linalg.norm(side)
        planes.append(np.append(side, side @ ring[i]))
    return np.array(planes)


def swept_triangles(ring_m: np.ndarray, sweep_m: np.ndarray) -> np.ndarray:
    """(4n - 4, 3, 3): every face split into triangles (fans), counter-clockwise from outside."""
    verts = swept_vertices(ring_m, sweep_m)
    tris = []
    for face in swept_faces(len(ring_m)):
        tris += [[verts[face[0]], verts[face[i]], verts[face[i + 1]]] for i in range(1, len(face) - 1)]
    return np.array(tris)


def ring_normal(ring_m: np.ndarray) -> np.ndarray:
    """The unit normal about which the ring turns counter-clockwise (Newell's method); zero for a
    ring of no area."""
    ring = np.asarray(ring_m, dtype=float)
    n = np.sum(np.cross(ring, np.roll(ring, -1, axis=0)), axis=0)
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 1e-12 else np.zeros(3)
