"""Cloud benchmark: a point cloud to the obstacle model (occupied voxels and their distance field,
daemon.core.occupancy), and the kernel's capsule bound against it.

    python -m bench.cloud [--points 100000] [--resolution 0.015] [--repeats 30]

The cloud: the default scene's plants as points on their surfaces, `--points` of them, with 2 mm
of noise (a depth camera's plant, not a typed one). Pinned to one core (the target is per core):
build time median and p99 over the repeats; then the same cloud with 10% of its points moved
(a plant pushed by the arm) built again (the model has no incremental update yet: that is the
figure to compare with the 10 ms target); then the kernel's distances for 10^4 configurations
with the cloud against the same scene's prisms.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.docs import pin_to_one_core  # noqa: E402
from daemon.core.collision import CollisionWorld  # noqa: E402
from daemon.core.occupancy import occupancy_from_points  # noqa: E402
from daemon.core.scene import Scene, default_scene  # noqa: E402
from mk2spec.robot import default_profile  # noqa: E402


def plant_points(n: int, seed: int = 0) -> np.ndarray:
    """n points on the default scene's prisms' side walls, 2 mm of noise."""
    rng = np.random.default_rng(seed)
    prisms = default_scene().prisms
    out = []
    for k, p in enumerate(prisms):
        m = n // len(prisms) + (1 if k < n % len(prisms) else 0)
        ring = np.array(p.polygon_m)
        edge = rng.integers(0, len(ring), m)
        s = rng.uniform(0, 1, m)[:, None]
        xy = ring[edge] + s * (np.roll(ring, -1, axis=0)[edge] - ring[edge])
        z = rng.uniform(p.z_min_m, p.z_max_m, m)
        out.append(np.column_stack([xy, z]))
    return np.vstack(out) + rng.normal(0.0, 0.002, (n, 3))


def _stats(samples_s: list[float]) -> str:
    ms = np.array(samples_s) * 1e3
    return f"median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cloud")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--resolution", type=float, default=0.015)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    pin_to_one_core()
    pts = plant_points(args.points)
    occupancy_from_points(pts, args.resolution)  # imports and caches warm
    build = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        field = occupancy_from_points(pts, args.resolution, "plants")
        build.append(time.perf_counter() - t0)
    print(
        f"{args.points} points -> {field.shape} grid, {field.occupied_count} occupied voxels "
        f"at {args.resolution * 1000:.0f} mm"
    )
    print(f"build: {_stats(build)}")
    moved = pts.copy()
    rng = np.random.default_rng(1)
    k = rng.choice(len(pts), len(pts) // 10, replace=False)
    moved[k] += rng.normal(0.0, 0.02, (len(k), 3))
    rebuild = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        occupancy_from_points(moved, args.resolution, "plants")
        rebuild.append(time.perf_counter() - t0)
    print(f"10% of the points moved, built again: {_stats(rebuild)}")
    profile = default_profile()
    base = default_scene()
    q = np.random.default_rng(2).uniform(profile.position_min_rad, profile.position_max_rad, (10_000, profile.dof))
    for label, scene in (
        ("prisms", Scene("prisms", base.prisms)),
        ("cloud", Scene("cloud", clouds=(field,))),
    ):
        world = CollisionWorld(profile, scene)
        world.kernel_distances(q[:10])  # compiled
        t0 = time.perf_counter()
        world.kernel_distances(q)
        dt = time.perf_counter() - t0
        print(f"kernel, {label}: {dt / len(q) * 1e6:.1f} us a configuration ({len(world.constraints)} constraints)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
