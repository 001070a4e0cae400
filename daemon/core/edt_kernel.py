"""The distance field's compiled parts (daemon.core.occupancy): the exact Euclidean distance
transform of a voxel grid, and the update that lowers a field where voxels became occupied.

The transform is Felzenszwalb and Huttenlocher's ("Distance Transforms of Sampled Functions",
Theory of Computing 8, 2012): separable, one pass per axis. Along the grid's last axis each
voxel's squared distance to the nearest occupied voxel of its row (two scans); then along each of
the other two axes the lower envelope of the parabolas (q - p)^2 + f(p) over the row's finite f,
read at every q. Every value is an integer sum of squares in voxels, exact in float64, and the
field is its square root times `scale` (a voxel's metres, shrunk so that float32's rounding never
lifts a distance above the true one). It is the same field as scipy's `distance_transform_edt`,
which a test compares it with; ours because an update needs the pieces (below), and it is several
times faster at the grids here (docs/perception.md).

The update (`lower_field`) is for a cloud's next frame on the same grid: voxels that became
occupied can only lower distances, voxels that became free can only raise them. A free voxel
leaves the field as it was (still a lower bound: the old set of voxels held the new one's kept
voxels). For the new ones, each voxel's distance d to the nearest new voxel is bounded below by

- within `radius` voxels (Chebyshev) of a new voxel: the exact distance to the new voxels
  within that cube ("the brush": the nearest new voxel is one of them, or it is farther than
  the cube's edge, which the next bound covers);
- everywhere: (radius + 1) voxels, since a new voxel outside the cube is at least that far, and
  the distance on the grid of 2 x 2 x 2 blocks to the nearest block holding a new voxel, 2 h per
  block step, less sqrt 3 h (each centre is within sqrt 3 / 2 h of its block's centre); the
  larger of the two.

The field's new value is the smallest of its old value, the bound and the brush: never above the
true distance to the new voxels or to the old ones, so never above the distance to the new
cloud's voxels; exact near the new voxels, looser far from them than a build would be (a build
from the frame makes it exact again).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def voxel_keys(points, resolution):
    """(keys (N, 3) int64: floor(point / resolution), their least key, their greatest key), one pass."""
    n = points.shape[0]
    keys = np.empty((n, 3), dtype=np.int64)
    lo = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, dtype=np.int64)
    for p in range(n):
        for a in range(3):
            key = np.int64(math.floor(points[p, a] / resolution))
            keys[p, a] = key
            lo[a] = min(lo[a], key)
            hi[a] = max(hi[a], key)
    return keys, lo, hi


@njit(cache=True)
def mark_voxels(occupied, keys, origin_key) -> None:
    """occupied[key - origin_key] = True for every key (all inside the grid)."""
    for p in range(keys.shape[0]):
        occupied[keys[p, 0] - origin_key[0], keys[p, 1] - origin_key[1], keys[p, 2] - origin_key[2]] = True


@njit(cache=True)
def _row_squared_distance(occupied_row, out) -> None:
    """out[q]: the squared distance in voxels from q to the nearest occupied voxel of the row
    (inf if none)."""
    n = occupied_row.shape[0]
    last = -1
    for q in range(n):
        if occupied_row[q]:
            last = q
        out[q] = math.inf if last < 0 else float(q - last)
    last = -1
    for q in range(n - 1, -1, -1):
        if occupied_row[q]:
            last = q
        if last >= 0 and float(last - q) < out[q]:
            out[q] = float(last - q)
    for q in range(n):
        out[q] = out[q] * out[q]


@njit(cache=True)
def _envelope(f, out, v, z) -> None:
    """out[q] = min_p (q - p)^2 + f[p] over the finite f[p] (inf if none): the lower envelope of
    the parabolas rooted at the finite samples, read at every q (v, z: scratch of len(f) + 1)."""
    n = f.shape[0]
    k = -1
    for q in range(n):
        if f[q] == math.inf:
            continue
        fq = f[q] + q * q
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -math.inf
            continue
        s = (fq - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        while s <= z[k]:  # z[0] is -inf: k stays >= 0
            k -= 1
            s = (fq - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        k += 1
        v[k] = q
        z[k] = s
    if k < 0:
        for q in range(n):
            out[q] = math.inf
        return
    j = 0
    for q in range(n):
        while j < k and z[j + 1] <= q:
            j += 1
        p = v[j]
        out[q] = (q - p) * (q - p) + f[p]


@njit(cache=True)
def squared_edt(occupied):
    """(nx, ny, nz) float64: each voxel's squared distance in voxels to the nearest occupied one
    (inf where none is)."""
    nx, ny, nz = occupied.shape
    sq = np.empty((nx, ny, nz))
    for i in range(nx):
        for j in range(ny):
            _row_squared_distance(occupied[i, j, :], sq[i, j, :])
    m = max(nx, ny)
    f, g = np.empty(m), np.empty(m)
    v, z = np.empty(m + 1, dtype=np.int64), np.empty(m + 1)
    for i in range(nx):
        for k in range(nz):
            for j in range(ny):
                f[j] = sq[i, j, k]
            _envelope(f[:ny], g[:ny], v, z)
            for j in range(ny):
                sq[i, j, k] = g[j]
    for j in range(ny):
        for k in range(nz):
            for i in range(nx):
                f[i] = sq[i, j, k]
            _envelope(f[:nx], g[:nx], v, z)
            for i in range(nx):
                sq[i, j, k] = g[i]
    return sq


@njit(cache=True)
def distance_field(occupied, scale):
    """(nx, ny, nz) float32: sqrt of the squared transform times `scale` (metres a voxel, shrunk)."""
    sq = squared_edt(occupied)
    nx, ny, nz = occupied.shape
    out = np.empty((nx, ny, nz), dtype=np.float32)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = math.sqrt(sq[i, j, k]) * scale
    return out


@njit(cache=True)
def lower_field(distance, added, radius, scale):
    """`distance` (float32, in place) lowered for the voxels `added` (bool, the same shape): the
    module's bound, then the brush of `radius` voxels around each added voxel. `scale` as in
    `distance_field`. Returns the number of added voxels."""
    nx, ny, nz = added.shape
    bx, by, bz = (nx + 1) // 2, (ny + 1) // 2, (nz + 1) // 2
    blocks = np.zeros((bx, by, bz), dtype=np.bool_)
    count = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if added[i, j, k]:
                    blocks[i // 2, j // 2, k // 2] = True
                    count += 1
    if count == 0:
        return 0
    block_sq = squared_edt(blocks)
    floor = (radius + 1) * scale
    diagonal = math.sqrt(3.0)
    bound = np.empty((bx, by, bz), dtype=np.float32)
    for i in range(bx):
        for j in range(by):
            for k in range(bz):
                bound[i, j, k] = max(floor, (2.0 * math.sqrt(block_sq[i, j, k]) - diagonal) * scale)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                b = bound[i // 2, j // 2, k // 2]
                if b < distance[i, j, k]:
                    distance[i, j, k] = b
    r = radius
    w = 2 * r + 1
    offsets = np.empty((w, w, w), dtype=np.float32)
    for a in range(w):
        for b in range(w):
            for c in range(w):
                offsets[a, b, c] = math.sqrt(float((a - r) ** 2 + (b - r) ** 2 + (c - r) ** 2)) * scale
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if not added[i, j, k]:
                    continue
                for a in range(max(0, i - r), min(nx, i + r + 1)):
                    for b in range(max(0, j - r), min(ny, j + r + 1)):
                        for c in range(max(0, k - r), min(nz, k + r + 1)):
                            d = offsets[a - i + r, b - j + r, c - k + r]
                            if d < distance[a, b, c]:
                                distance[a, b, c] = d
    return count
