"""A point cloud as an obstacle the certificate can trust: occupied voxels and a Euclidean
distance field over them (issue #31).

The obstacle is the union S of the occupied voxels' cubes: a voxel of side `resolution_m` is
occupied when a point of the cloud falls in it (a point's true surface may lie anywhere in its
voxel, so the whole cube counts). The grid is aligned to multiples of the resolution in the
robot's base frame, so that its voxels are exactly an octree's leaves (fcl's `OcTree`, the
independent reference every path is re-certified with, `octree_data`).

The distance field D(v) is, for every voxel v of the grid, the exact Euclidean distance between
its centre and the nearest occupied voxel's centre (daemon.core.edt_kernel). For a point
x in voxel v, and any y in an occupied cube o,

    |x - y| >= |c(v) - c(o)| - |x - c(v)| - |y - c(o)| >= D(v) - |x - c(v)| - (sqrt 3 / 2) h,

a point outside the grid at least its box point's bound less its distance to that point; and
any point is at least its distance to the occupied cubes' bounding box from S: `lower_bound_m`
is the larger of the two, never above the true distance to S. Within the grid (the cloud and
PAD_M around it) it is within a voxel's diagonal, sqrt 3 h, of the true distance. The kernel's
compiled copy of the same bound is `daemon.core.field_kernel._field_bound`.

A cloud's next frame on the same grid (`update_occupancy`: a camera's view of the same plants, a
leaf pushed) lowers the field where voxels became occupied and leaves it where they became free:
a bound still, never above the true distance, exact near the new voxels and looser far from
them (`exact` False) until a build from a frame makes it exact again. A frame with a point
outside the grid, or more new voxels than the field had, is built instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mk2spec.errors import InputError

RESOLUTION_RANGE_M = (0.005, 0.05)
DEFAULT_CLOUD_RESOLUTION_M = 0.015
# The grid reaches this far beyond the cloud: within it the bound is within a voxel's diagonal of
# the true distance; beyond it (where the kernel needs no exact value) it may be looser.
PAD_M = 0.05
MAX_POINTS = 2_000_000
MAX_COORDINATE_M = 1000.0  # no point of a plant is farther from the base (and voxel keys stay far from overflow)
MAX_VOXELS = 32_000_000  # the grid, occupied or not (float32 field: 128 MB at most)
OCTREE_DEPTH = 16  # octomap's: keys 0..65535, the origin at key 32768
_KEY_ORIGIN = 1 << (OCTREE_DEPTH - 1)
# A fruit's own points lie within this of its detected sphere (a RealSense-class sensor's noise at
# ~0.7 m, 3 sigma ~3 mm, and a detection's position error): daemon.core.occupancy.without_fruits.
FRUIT_SURFACE_M = 0.005
UPDATE_BRUSH_VOXELS = 3  # an update's exact reach around each new voxel (daemon.core.edt_kernel)
# In voxels, then metres shrunk by 1e-6: float32's rounding (6e-8 relative) never lifts a distance
# above the true one.
_SHRINK = 1.0 - 1e-6


@dataclass(frozen=True, eq=False)  # equal only to itself: two clouds are told apart by identity
class OccupancyField:
    name: str
    resolution_m: float
    origin_m: np.ndarray  # (3,) the grid's lowest corner, a multiple of the resolution
    occupied: np.ndarray  # (nx, ny, nz) bool
    distance_m: np.ndarray  # (nx, ny, nz) float32: centre to the nearest occupied centre
    points: int  # in the cloud it was built (or last updated) from
    box_lo_m: np.ndarray  # (3,) the occupied cubes' bounding box
    box_hi_m: np.ndarray
    exact: bool = True  # False after an update: a lower bound still, looser far from what changed

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.occupied.shape

    @property
    def upper_m(self) -> np.ndarray:
        return self.origin_m + np.array(self.shape) * self.resolution_m

    @property
    def occupied_count(self) -> int:
        return int(self.occupied.sum())

    def occupied_centres_m(self) -> np.ndarray:
        """(M, 3) the occupied voxels' centres."""
        return self.origin_m + (np.argwhere(self.occupied) + 0.5) * self.resolution_m

    def lower_bound_m(self, x_m: np.ndarray) -> np.ndarray:
        """(N,) a lower bound of the distance from each point (N, 3) to the occupied cubes."""
        x = np.atleast_2d(np.asarray(x_m, dtype=float))
        h = self.resolution_m
        box = np.clip(x, self.origin_m, self.upper_m)
        outside = np.linalg.norm(x - box, axis=1)
        idx = np.minimum(((box - self.origin_m) / h).astype(np.int64), np.array(self.shape) - 1)
        centre = self.origin_m + (idx + 0.5) * h
        d = self.distance_m[idx[:, 0], idx[:, 1], idx[:, 2]].astype(float)
        inside = d - np.linalg.norm(box - centre, axis=1) - 0.5 * math.sqrt(3.0) * h - outside
        lo, hi = self.occupied_box_m
        bbox = np.linalg.norm(x - np.clip(x, lo, hi), axis=1)  # every occupied cube is in this box
        return np.maximum(inside, bbox)

    @property
    def occupied_box_m(self) -> tuple[np.ndarray, np.ndarray]:
        """The occupied cubes' bounding box (at a build, the grid less its padding)."""
        return self.box_lo_m, self.box_hi_m


def check_points(points_m, what: str = "cloud") -> np.ndarray:
    """(N, 3) finite metres, or an InputError naming the field, the value and the limit."""
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{what}: expected N x 3 points in metres, got an array of shape {pts.shape}")
    if len(pts) == 0:
        raise InputError(f"{what}: no points")
    if len(pts) > MAX_POINTS:
        raise InputError(f"{what}: {len(pts)} points, more than the {MAX_POINTS} allowed")
    if not np.isfinite(pts).all():
        i = int(np.argmax(~np.isfinite(pts).all(axis=1)))
        raise InputError(f"{what}: point {i} is not finite: {pts[i].tolist()}")
    if np.abs(pts).max() > MAX_COORDINATE_M:
        i = int(np.argmax(np.abs(pts).max(axis=1) > MAX_COORDINATE_M))
        raise InputError(f"{what}: point {i} {pts[i].tolist()} is beyond {MAX_COORDINATE_M:.0f} m of the base")
    return pts


def occupancy_from_points(
    points_m, resolution_m: float = DEFAULT_CLOUD_RESOLUTION_M, name: str = "cloud"
) -> OccupancyField:
    """The cloud's occupied voxels and their distance field, on a grid that covers the cloud."""
    lo_r, hi_r = RESOLUTION_RANGE_M
    if not (lo_r <= resolution_m <= hi_r):
        raise InputError(f"{name}: resolution_m {resolution_m!r} outside {lo_r}..{hi_r} m")
    pts = check_points(points_m, name)
    h = float(resolution_m)
    from daemon.core.edt_kernel import distance_field, mark_voxels, voxel_keys  # compiled: with the first cloud

    keys, key_lo, key_hi = voxel_keys(pts, h)
    pad = int(math.ceil(PAD_M / h))
    lo, hi = key_lo - pad, key_hi + pad
    if (np.abs(np.concatenate([lo, hi])) >= _KEY_ORIGIN).any():
        raise InputError(f"{name}: points beyond {_KEY_ORIGIN * h:.0f} m of the base (an octree's reach)")
    shape = tuple(int(v) for v in hi - lo + 1)
    n_voxels = shape[0] * shape[1] * shape[2]
    if n_voxels > MAX_VOXELS:
        extent = ", ".join(f"{s * h:.2f}" for s in shape)
        raise InputError(
            f"{name}: the cloud spans {extent} m, {n_voxels} voxels at {h * 1000:.0f} mm (limit {MAX_VOXELS}); "
            "crop it or coarsen resolution_m"
        )
    occupied = np.zeros(shape, dtype=bool)
    mark_voxels(occupied, keys, lo)
    distance = distance_field(occupied, h * _SHRINK)
    return _field(name, h, lo, occupied, distance, len(pts), (key_lo, key_hi), exact=True)


def without_fruits(field: OccupancyField, fruits) -> OccupancyField:
    """The cloud less its fruits' voxels (issue #31: a camera that sees a fruit puts it in the
    cloud, yet it is no obstacle to its own grasp, and as a scene's fruit it is already one, its
    sphere, to every other motion): every occupied voxel whose centre is within a fruit's radius,
    FRUIT_SURFACE_M and half a voxel's diagonal of the fruit's centre (any voxel a point of its
    surface can fall in, the sensor's noise and the detection's error allowed for). That shell may
    hold a leaf's or the truss's voxels too, up to a voxel's diagonal and FRUIT_SURFACE_M beyond
    the fruit: they go with it. The same field when no voxel is a fruit's."""
    h = field.resolution_m
    centres = field.occupied_centres_m()
    keep = np.ones(len(centres), dtype=bool)
    for f in fruits:
        reach = f.radius_m + FRUIT_SURFACE_M + 0.5 * math.sqrt(3.0) * h
        keep &= np.linalg.norm(centres - np.asarray(f.position_m), axis=1) > reach
    if keep.all():
        return field
    if not keep.any():
        raise InputError(f"cloud {field.name}: every one of its {len(centres)} voxels is a fruit's")
    return replace(occupancy_from_points(centres[keep], h, field.name), points=field.points)


def update_occupancy(field: OccupancyField, points_m) -> OccupancyField:
    """The same cloud's next frame `points_m` on `field`'s grid: its voxels, and the field lowered
    where voxels became occupied (module docstring). Built afresh instead (exact again) when a
    point falls outside the grid or the frame adds more voxels than the field had occupied."""
    pts = check_points(points_m, field.name)
    h = field.resolution_m
    from daemon.core.edt_kernel import lower_field, mark_voxels, voxel_keys

    keys, key_lo, key_hi = voxel_keys(pts, h)
    lo = np.round(field.origin_m / h).astype(np.int64)
    if (key_lo < lo).any() or (key_hi >= lo + np.array(field.shape)).any():
        return occupancy_from_points(pts, h, field.name)
    occupied = np.zeros(field.shape, dtype=bool)
    mark_voxels(occupied, keys, lo)
    added = occupied & ~field.occupied
    if np.count_nonzero(added) > field.occupied_count:
        return occupancy_from_points(pts, h, field.name)
    distance = field.distance_m.copy()
    lower_field(distance, added, UPDATE_BRUSH_VOXELS, h * _SHRINK)
    exact = field.exact and not added.any() and not (field.occupied & ~occupied).any()
    return _field(field.name, h, lo, occupied, distance, len(pts), (key_lo, key_hi), exact=exact)


def _field(name, h, grid_lo, occupied, distance, points, key_box, exact) -> OccupancyField:
    """The value, its arrays read-only; the grid's origin and the occupied box from their keys."""
    origin = grid_lo.astype(float) * h
    box_lo, box_hi = key_box[0].astype(float) * h, (key_box[1] + 1).astype(float) * h
    for a in (origin, distance, occupied, box_lo, box_hi):
        a.flags.writeable = False
    return OccupancyField(name, h, origin, occupied, distance, points, box_lo, box_hi, exact)


def octree_data(field: OccupancyField) -> bytes:
    """The occupied voxels as octomap's binary tree data (what fcl.OcTree reads): every node as
    two bytes of its eight children's kinds (child i at bits 2(i % 4) and 2(i % 4) + 1 of byte
    i // 4: the upper bit alone an occupied leaf, both bits a node with children, neither unknown),
    depth first, children in octomap's order (bit 0 of the index x, bit 1 y, bit 2 z); the leaves
    at full depth, one per voxel."""
    keys = np.argwhere(field.occupied) + np.round(field.origin_m / field.resolution_m).astype(np.int64) + _KEY_ORIGIN
    keys = np.unique(keys, axis=0)
    out = bytearray()

    def node(sel: np.ndarray, depth: int) -> None:
        # The children of a node at `depth` (0 = the root) split on bit OCTREE_DEPTH - 1 - depth.
        bit = OCTREE_DEPTH - 1 - depth
        child = ((sel[:, 0] >> bit) & 1) | (((sel[:, 1] >> bit) & 1) << 1) | (((sel[:, 2] >> bit) & 1) << 2)
        present = np.zeros(8, dtype=bool)
        present[np.unique(child)] = True
        leaf = bit == 0
        kinds = [(0b10 if leaf else 0b11) if present[i] else 0 for i in range(8)]  # bits (idx+1, idx)
        lo = sum(k << (2 * i) for i, k in enumerate(kinds[:4]))
        hi = sum(k << (2 * i) for i, k in enumerate(kinds[4:]))
        out.extend((lo, hi))
        if not leaf:
            for i in range(8):
                if present[i]:
                    node(sel[child == i], depth + 1)

    if len(keys):
        node(keys, 0)
    return bytes(out)
