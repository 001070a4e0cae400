"""The kernel's bound of a capsule's distance to a cloud's occupied voxels (daemon.core.occupancy),
compiled: the same point bound as `OccupancyField.lower_bound_m`, then along the capsule's axis.

The fields are flat: every field's distance grid raveled into one float32 array, and per field a
row of `meta` (origin x, y, z, resolution, nx, ny, nz, offset into the flat array, the occupied
cubes' box: lo x, y, z, hi x, y, z).

Along an axis a -> b the bound is sampled at spacing delta <= the resolution; between two samples
t_k, t_k+1 with bounds l_k, l_k+1 every axis point s is at least max(l_k - (s - t_k),
l_k+1 - (t_k+1 - s)) from the voxels (the distance is 1-Lipschitz), so at least
(l_k + l_k+1 - delta) / 2: the minimum of that over the intervals bounds the whole axis. A field
whose occupied cubes' box is farther than `exact_beyond` from the whole axis needs no samples:
that box's distance from the axis's midpoint less half the axis's length bounds it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FIELD_META = 14  # columns of a field's row
_HALF_DIAGONAL = 0.5 * math.sqrt(3.0)


def flatten_fields(fields) -> tuple[np.ndarray, np.ndarray]:
    """(flat distances float32, meta (n, FIELD_META) float64) for the kernel."""
    meta = np.zeros((len(fields), FIELD_META))
    flats, offset = [], 0
    for i, f in enumerate(fields):
        nx, ny, nz = f.shape
        lo, hi = f.occupied_box_m
        meta[i] = (*f.origin_m, f.resolution_m, nx, ny, nz, offset, *lo, *hi)
        flats.append(np.ascontiguousarray(f.distance_m, dtype=np.float32).ravel())
        offset += nx * ny * nz
    flat = np.concatenate(flats) if flats else np.zeros(0, dtype=np.float32)
    return flat, meta


@njit(cache=True)
def _box_distance(x, y, z, meta, fi) -> tuple[float, float, float, float]:
    """The point's distance to field fi's grid box, and the box point nearest it."""
    h = meta[fi, 3]
    cx = min(max(x, meta[fi, 0]), meta[fi, 0] + meta[fi, 4] * h)
    cy = min(max(y, meta[fi, 1]), meta[fi, 1] + meta[fi, 5] * h)
    cz = min(max(z, meta[fi, 2]), meta[fi, 2] + meta[fi, 6] * h)
    return math.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2), cx, cy, cz


@njit(cache=True)
def _occupied_box_distance(x, y, z, meta, fi) -> float:
    """The point's distance to the box of field fi's occupied cubes."""
    p = (x, y, z)
    out = 0.0
    for k in range(3):
        g = max(meta[fi, 8 + k] - p[k], 0.0, p[k] - meta[fi, 11 + k])
        out += g * g
    return math.sqrt(out)


@njit(cache=True)
def _field_bound(x, y, z, flat, meta, fi) -> float:
    """A lower bound of the distance from (x, y, z) to field fi's occupied cubes."""
    outside, cx, cy, cz = _box_distance(x, y, z, meta, fi)
    h = meta[fi, 3]
    nx, ny, nz = int(meta[fi, 4]), int(meta[fi, 5]), int(meta[fi, 6])
    i = min(int((cx - meta[fi, 0]) / h), nx - 1)
    j = min(int((cy - meta[fi, 1]) / h), ny - 1)
    k = min(int((cz - meta[fi, 2]) / h), nz - 1)
    ex = cx - (meta[fi, 0] + (i + 0.5) * h)
    ey = cy - (meta[fi, 1] + (j + 0.5) * h)
    ez = cz - (meta[fi, 2] + (k + 0.5) * h)
    d = flat[int(meta[fi, 7]) + (i * ny + j) * nz + k]
    inside = d - math.sqrt(ex * ex + ey * ey + ez * ez) - _HALF_DIAGONAL * h - outside
    return max(inside, _occupied_box_distance(x, y, z, meta, fi))


@njit(cache=True)
def segment_field(a, b, flat, meta, fi, exact_beyond) -> float:
    """A lower bound of the distance from the segment a -> b to field fi's occupied cubes."""
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    far = _occupied_box_distance(a[0] + 0.5 * dx, a[1] + 0.5 * dy, a[2] + 0.5 * dz, meta, fi) - 0.5 * length
    if far >= exact_beyond:
        return far
    n = max(1, int(math.ceil(length / meta[fi, 3])))
    delta = length / n
    prev = _field_bound(a[0], a[1], a[2], flat, meta, fi)
    best = math.inf
    for s in range(1, n + 1):
        t = s / n
        cur = _field_bound(a[0] + t * dx, a[1] + t * dy, a[2] + t * dz, flat, meta, fi)
        best = min(best, 0.5 * (prev + cur - delta))
        prev = cur
    return max(best, far)
