"""Cloud benchmark: a point cloud to the obstacle model (occupied voxels and their distance field,
daemon.core.occupancy), and the kernel's capsule bound against it.

    python -m bench.cloud [--points 100000] [--resolution 0.015] [--repeats 30]

The cloud: the default scene's plants as points on their surfaces, `--points` of them, with 2 mm
of noise (a depth camera's plant, not a typed one). Pinned to one core (the target is per core):
build time median and p99 over the repeats; then the cloud's next frame with 10% of its points
changed, as an update on the model's grid (`update_occupancy`): a leaf pushed (the highest tenth
of one plant's points moved 2 cm sideways, on the grid) and a tenth of the points at random
moved by 2 cm of noise (some leave the grid: then the update is a build), with what the update
gives away against a build from the same frame; then the kernel's distances for 10^4
configurations with the cloud against the same scene's prisms.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.docs import pin_to_one_core  # noqa: E402
from daemon.core.collision import CollisionWorld  # noqa: E402
from daemon.core.occupancy import occupancy_from_points, update_occupancy  # noqa: E402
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
    rng = np.random.default_rng(1)
    pushed = pts.copy()
    first = np.flatnonzero(np.arange(len(pts)) < len(pts) // len(default_scene().prisms))  # one plant's points
    top = first[np.argsort(-pts[first, 2])[: len(pts) // 10]]
    pushed[top, 1] += 0.02
    noisy = pts.copy()
    k = rng.choice(len(pts), len(pts) // 10, replace=False)
    noisy[k] += rng.normal(0.0, 0.02, (len(k), 3))
    for label, frame in (("a leaf pushed 2 cm", pushed), ("10% of the points at random, 2 cm noise", noisy)):
        update_occupancy(field, frame)  # compiled
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            upd = update_occupancy(field, frame)
            times.append(time.perf_counter() - t0)
        added = int((upd.occupied & ~field.occupied).sum()) if upd.shape == field.shape else None
        built = occupancy_from_points(frame, args.resolution, "plants")
        how = "built (a point left the grid)" if added is None else f"updated, {added} voxels added"
        print(f"update, {label}: {_stats(times)}; {how}")
        if added is not None and built.shape == upd.shape:
            loss_mm = (built.distance_m - upd.distance_m) * 1e3
            print(
                f"  against a build from the frame: the field lower by {loss_mm.mean():.2f} mm on average, "
                f"max {loss_mm.max():.1f} mm"
            )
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
