"""A simulated depth camera (issue #31): triangles in, a depth image and its point cloud out, as a
RealSense-class sensor would see them, so that tests and benchmarks plan on clouds no one typed.

    python -m firmware_sim.camera MESH.npy --pose X,Y,Z,ROLL,PITCH,YAW -o CLOUD.npy [--depth DEPTH.npy]
                                  [--seed N] [--noise-at-1m M] [--dropout F] [--ideal]

MESH.npy: (T, 3, 3) triangles, metres, in the robot's base frame (the world the camera looks at;
this process knows nothing of scenes, as a camera does not). The pose is the camera's optical
frame in the base frame (z forward, x right, y down; roll, pitch, yaw in deg, applied as
R = Rz(yaw) Ry(pitch) Rx(roll) to the optical frame that looks along the base's +x with its y
down: a camera at rest looks along +x, level).

The image is a z-buffer (`render_depth`, compiled): every triangle projected through the pinhole
(848 x 480 px, 87 deg horizontal field of view by default), each pixel centre inside it given
the triangle's depth at that point (1/z interpolated in screen space, exact for a plane), the
nearest kept: leaves and fruit occlude what is behind them. Triangles with a corner nearer than
`min_range_m` are not drawn (a sensor sees nothing that close). Then the sensor's effects
(`sensor_effects`): depth noise growing with the square of the depth (sigma = noise_at_1m_m z^2,
a stereo camera's), pixels beyond `max_range_m` and a fraction `dropout` of the rest lost (depth
0, no return). `depth_to_points` back-projects the valid pixels into the base frame.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np
from numba import njit

# The optical frame at rest: looking along the base's +x, x to the right (-y), y down (-z).
_AT_REST = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class DepthCamera:
    width_px: int = 848
    height_px: int = 480
    hfov_deg: float = 87.0
    min_range_m: float = 0.15
    max_range_m: float = 3.0
    noise_at_1m_m: float = 0.002  # depth noise sigma at 1 m; sigma(z) = noise_at_1m_m * z^2
    dropout: float = 0.02  # of the valid pixels, lost at random

    def __post_init__(self) -> None:
        checks = (
            ("width_px", self.width_px, 16, 4096),
            ("height_px", self.height_px, 16, 4096),
            ("hfov_deg", self.hfov_deg, 10.0, 150.0),
            ("min_range_m", self.min_range_m, 0.01, 1.0),
            ("max_range_m", self.max_range_m, self.min_range_m, 20.0),
            ("noise_at_1m_m", self.noise_at_1m_m, 0.0, 0.1),
            ("dropout", self.dropout, 0.0, 0.9),
        )
        for name, value, lo, hi in checks:
            if not (lo <= value <= hi):
                raise ValueError(f"camera.{name}: {value!r} outside {lo}..{hi}")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / math.tan(math.radians(0.5 * self.hfov_deg))


def camera_pose(x_m: float, y_m: float, z_m: float, roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0) -> np.ndarray:
    """The optical frame's pose in the base frame (4 x 4): at rest it looks along +x, level."""
    r, p, y = (math.radians(v) for v in (roll_deg, pitch_deg, yaw_deg))
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx @ _AT_REST
    pose[:3, 3] = (x_m, y_m, z_m)
    return pose


@njit(cache=True)
def _rasterize(tri_cam, f, cx, cy, width, height, near, depth):
    """The z-buffer of triangles in the camera frame (T, 3, 3) into depth (height, width)."""
    for t in range(tri_cam.shape[0]):
        z0, z1, z2 = tri_cam[t, 0, 2], tri_cam[t, 1, 2], tri_cam[t, 2, 2]
        if z0 < near or z1 < near or z2 < near:
            continue
        u0 = cx + f * tri_cam[t, 0, 0] / z0
        v0 = cy + f * tri_cam[t, 0, 1] / z0
        u1 = cx + f * tri_cam[t, 1, 0] / z1
        v1 = cy + f * tri_cam[t, 1, 1] / z1
        u2 = cx + f * tri_cam[t, 2, 0] / z2
        v2 = cy + f * tri_cam[t, 2, 1] / z2
        area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
        if abs(area) < 1e-12:
            continue
        i_lo = max(int(math.floor(min(u0, u1, u2) - 0.5)), 0)
        i_hi = min(int(math.ceil(max(u0, u1, u2) - 0.5)), width - 1)
        j_lo = max(int(math.floor(min(v0, v1, v2) - 0.5)), 0)
        j_hi = min(int(math.ceil(max(v0, v1, v2) - 0.5)), height - 1)
        for j in range(j_lo, j_hi + 1):
            pv = j + 0.5
            for i in range(i_lo, i_hi + 1):
                pu = i + 0.5
                w0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / area
                w1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / area
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = 1.0 / (w0 / z0 + w1 / z1 + w2 / z2)
                if depth[j, i] == 0.0 or z < depth[j, i]:
                    depth[j, i] = z
    return depth


def render_depth(camera: DepthCamera, pose: np.ndarray, triangles_m: np.ndarray) -> np.ndarray:
    """The ideal depth image (height, width) in metres of z, 0 where nothing was hit."""
    tri = np.asarray(triangles_m, dtype=float).reshape(-1, 3, 3)
    rot, origin = pose[:3, :3], pose[:3, 3]
    tri_cam = np.ascontiguousarray((tri - origin) @ rot)  # base -> camera: R^T (x - o)
    depth = np.zeros((camera.height_px, camera.width_px))
    return _rasterize(
        tri_cam,
        camera.focal_px,
        0.5 * camera.width_px,
        0.5 * camera.height_px,
        camera.width_px,
        camera.height_px,
        camera.min_range_m,
        depth,
    )


def sensor_effects(camera: DepthCamera, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noise growing with z^2, nothing beyond max_range_m, and a fraction of the pixels lost."""
    out = depth + rng.normal(0.0, 1.0, depth.shape) * camera.noise_at_1m_m * depth * depth
    lost = (depth == 0.0) | (depth > camera.max_range_m) | (rng.random(depth.shape) < camera.dropout)
    out[lost] = 0.0
    return out


def depth_to_points(camera: DepthCamera, pose: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 3) the valid pixels' points in the base frame."""
    j, i = np.nonzero(depth > 0.0)
    z = depth[j, i]
    f = camera.focal_px
    cam = np.column_stack([(i + 0.5 - 0.5 * camera.width_px) * z / f, (j + 0.5 - 0.5 * camera.height_px) * z / f, z])
    return cam @ pose[:3, :3].T + pose[:3, 3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_sim.camera", description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh", help="(T, 3, 3) triangles in metres, base frame (.npy)")
    ap.add_argument("--pose", required=True, metavar="X,Y,Z,ROLL,PITCH,YAW", help="m and deg")
    ap.add_argument("-o", "--output", required=True, help="the cloud, (N, 3) metres (.npy)")
    ap.add_argument("--depth", help="also the depth image (.npy, metres, 0 = no return)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise-at-1m", type=float, default=DepthCamera.noise_at_1m_m, metavar="M")
    ap.add_argument("--dropout", type=float, default=DepthCamera.dropout)
    ap.add_argument("--ideal", action="store_true", help="no noise, no dropouts")
    args = ap.parse_args(argv)
    try:
        pose_values = [float(v) for v in args.pose.split(",")]
        if len(pose_values) != 6:
            raise ValueError(f"expected 6 numbers, got {len(pose_values)}")
        camera = DepthCamera(
            noise_at_1m_m=0.0 if args.ideal else args.noise_at_1m, dropout=0.0 if args.ideal else args.dropout
        )
        mesh = np.load(args.mesh, allow_pickle=False)
        if mesh.ndim != 3 or mesh.shape[1:] != (3, 3):
            raise ValueError(f"{args.mesh}: expected (T, 3, 3) triangles, got shape {mesh.shape}")
    except (ValueError, OSError) as exc:
        print(f"firmware_sim.camera: {exc}", file=sys.stderr)
        return 2
    pose = camera_pose(*pose_values)
    depth = sensor_effects(camera, render_depth(camera, pose, mesh), np.random.default_rng(args.seed))
    points = depth_to_points(camera, pose, depth)
    np.save(args.output, points)
    if args.depth:
        np.save(args.depth, depth.astype(np.float32))
    print(f"{len(points)} points of {depth.size} pixels -> {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
