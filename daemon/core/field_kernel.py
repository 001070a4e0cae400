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

That bound is within ~3 voxels of the true distance to the cubes (the voxel's centre stands in
for the point, twice, and the nearest centre for the nearest cube). Where it says a capsule is
inside the margin, `segment_cubes` answers exactly instead: the distance from the axis to every
occupied cube near it, each cube's box in closed form (the distance along a segment to a box is
convex and piecewise quadratic between the points where the segment crosses the box's slabs).
A capsule the field bound puts inside the margin while its true clearance to the cubes keeps
it (a start beside a plant: up to ~3 voxels' worth of clearance the bound gives away) is then
free, as fcl's OcTree, the reference, finds it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FIELD_META = 14  # columns of a field's row
_HALF_DIAGONAL = 0.5 * math.sqrt(3.0)


def flatten_fields(fields) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat distances float32, flat occupancy uint8, meta (n, FIELD_META) float64) for the
    kernel: both grids raveled in the same order, at the same offsets."""
    meta = np.zeros((len(fields), FIELD_META))
    flats, occupied, offset = [], [], 0
    for i, f in enumerate(fields):
        nx, ny, nz = f.shape
        lo, hi = f.occupied_box_m
        meta[i] = (*f.origin_m, f.resolution_m, nx, ny, nz, offset, *lo, *hi)
        flats.append(np.ascontiguousarray(f.distance_m, dtype=np.float32).ravel())
        occupied.append(np.ascontiguousarray(f.occupied, dtype=np.uint8).ravel())
        offset += nx * ny * nz
    flat = np.concatenate(flats) if flats else np.zeros(0, dtype=np.float32)
    occ = np.concatenate(occupied) if occupied else np.zeros(0, dtype=np.uint8)
    return flat, occ, meta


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


@njit(cache=True)
def _gap(p, lo, hi) -> float:
    return lo - p if p < lo else (p - hi if p > hi else 0.0)


@njit(cache=True)
def _box_sq(a, d, t, lo, hi) -> float:
    """The squared distance from a + t d to the box [lo, hi] (3-vectors)."""
    out = 0.0
    for i in range(3):
        g = _gap(a[i] + t * d[i], lo[i], hi[i])
        out += g * g
    return out


@njit(cache=True)
def segment_box_sq(a, d, lo, hi, ts) -> float:
    """The squared distance from the segment a + t d, 0 <= t <= 1, to the box [lo, hi]: the least
    of the ends, the slab crossings and each piece's own minimum (on a piece every axis's gap is
    one linear expression, so the squared distance is a quadratic). ts: scratch of 8."""
    n = 2
    ts[0], ts[1] = 0.0, 1.0
    for i in range(3):
        if d[i] != 0.0:
            for edge in (lo[i], hi[i]):
                t = (edge - a[i]) / d[i]
                if 0.0 < t < 1.0:
                    ts[n] = t
                    n += 1
    ts[:n].sort()
    best = np.inf
    for k in range(n):
        best = min(best, _box_sq(a, d, ts[k], lo, hi))
    for k in range(n - 1):
        mid = 0.5 * (ts[k] + ts[k + 1])
        num = den = 0.0
        for i in range(3):
            p = a[i] + mid * d[i]
            if p < lo[i] or p > hi[i]:
                edge = lo[i] if p < lo[i] else hi[i]
                num += d[i] * (a[i] - edge)
                den += d[i] * d[i]
        if den > 0.0:
            t = -num / den
            if ts[k] < t < ts[k + 1]:
                best = min(best, _box_sq(a, d, t, lo, hi))
    return best


@njit(cache=True)
def segment_cubes(a, b, occ, meta, fi, cap) -> float:
    """The distance from the segment a -> b to field fi's occupied cubes, exactly, or `cap` when
    every cube is at least that far: the cubes within cap of the segment's box are looked at, each
    first against its centre (a cube is no nearer than its centre less half its diagonal)."""
    h = meta[fi, 3]
    nx, ny, nz, off = int(meta[fi, 4]), int(meta[fi, 5]), int(meta[fi, 6]), int(meta[fi, 7])
    d = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    c = np.empty(3)
    ts = np.empty(8)
    rng = np.empty(6, dtype=np.int64)
    dims = (nx, ny, nz)
    for i in range(3):
        d[i] = b[i] - a[i]
        first = int(math.floor((min(a[i], b[i]) - cap - meta[fi, i]) / h))
        last = int(math.floor((max(a[i], b[i]) + cap - meta[fi, i]) / h))
        rng[2 * i] = max(first, 0)
        rng[2 * i + 1] = min(last, dims[i] - 1)
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    best = cap
    best_sq = cap * cap
    for i in range(rng[0], rng[1] + 1):
        for j in range(rng[2], rng[3] + 1):
            row = off + (i * ny + j) * nz
            for k in range(rng[4], rng[5] + 1):
                if occ[row + k] == 0:
                    continue
                c[0] = meta[fi, 0] + (i + 0.5) * h
                c[1] = meta[fi, 1] + (j + 0.5) * h
                c[2] = meta[fi, 2] + (k + 0.5) * h
                t = 0.0
                if dd > 0.0:
                    t = ((c[0] - a[0]) * d[0] + (c[1] - a[1]) * d[1] + (c[2] - a[2]) * d[2]) / dd
                    t = min(max(t, 0.0), 1.0)
                ex, ey, ez = a[0] + t * d[0] - c[0], a[1] + t * d[1] - c[1], a[2] + t * d[2] - c[2]
                if math.sqrt(ex * ex + ey * ey + ez * ez) - _HALF_DIAGONAL * h >= best:
                    continue
                for q in range(3):
                    lo[q] = c[q] - 0.5 * h
                    hi[q] = c[q] + 0.5 * h
                s = segment_box_sq(a, d, lo, hi, ts)
                if s < best_sq:
                    best_sq = s
                    best = math.sqrt(s)
    return best
