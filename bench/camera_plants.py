"""Plans on what a depth camera saw (issue #31): generated plants of stems and leaves
(daemon.core.plantgen) rendered by the simulated camera (firmware_sim.camera), the cloud the
only obstacle, every fruit planned from home; each returned motion (already re-certified by fcl's
OcTree of the cloud, as every plan is) checked against the true stems and leaves with fcl, densely.
The reference: the same planner on the plant's true geometry (its stems and leaves as convex
extrusions, no cloud), which fruits it reaches and in what planning time.

    python -m bench.camera_plants [--scenes 50] [--resolution 0.01] [--fruit-points]

Prints per scene the points, the model's build time, the fruits reached on the cloud and on the
truth, and the smallest clearance to the true mesh; then the fruits the truth reaches that the
cloud does not, the first-answer planning medians and p95 of both (on the fruits both reach) and
their ratio, and the worst clearance. Pinned to one core.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.docs import pin_to_one_core  # noqa: E402
from daemon.core.collision import CollisionWorld  # noqa: E402
from daemon.core.meshes import mesh_clearance, mesh_object  # noqa: E402
from daemon.core.occupancy import occupancy_from_points, without_fruits  # noqa: E402
from daemon.core.pick import FruitTarget, PickPlanner  # noqa: E402
from daemon.core.plantgen import tomato_plant  # noqa: E402
from daemon.core.scene import Scene  # noqa: E402
from firmware_sim.camera import DepthCamera, camera_pose, depth_to_points, render_depth, sensor_effects  # noqa: E402
from mk2spec.errors import PickdError  # noqa: E402
from mk2spec.robot import default_profile  # noqa: E402

CAMERA_POSE = camera_pose(0.05, 0.0, 0.55, pitch_deg=30.0)  # on the cart, looking down at the plant


def seen_cloud(plant, camera: DepthCamera, seed: int, fruit_points: bool = False) -> np.ndarray:
    """The plant as the camera sees it, its fruits hiding what is behind them and taken out (a
    detector's segmentation), or left in (`fruit_points`: the scene takes them out, by the
    fruits' detections: daemon.core.occupancy.without_fruits)."""
    seen = render_depth(camera, CAMERA_POSE, np.vstack([plant.triangles_m, plant.fruit_triangles_m()]))
    if not fruit_points:
        fruit_px = render_depth(camera, CAMERA_POSE, plant.fruit_triangles_m())
        seen[(fruit_px > 0) & (np.abs(seen - fruit_px) < 1e-9)] = 0.0
    return depth_to_points(camera, CAMERA_POSE, sensor_effects(camera, seen, np.random.default_rng(seed)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.camera_plants")
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--resolution", type=float, default=0.01)
    ap.add_argument(
        "--fruit-points",
        action="store_true",
        help="the fruits' own pixels left in the cloud (the scene takes them out)",
    )
    args = ap.parse_args(argv)
    pin_to_one_core()
    profile, camera = default_profile(), DepthCamera()
    world = CollisionWorld(profile, Scene("empty"))
    builds, plans, clearances, reached, fruits = [], [], [], 0, 0
    paired: list[tuple[float, float]] = []  # (cloud, truth) planning times of the fruits both reach
    missed: list[str] = []  # fruits the truth reaches and the cloud does not
    truth_reached = 0
    why: dict[str, int] = {}  # the cloud planner's refusals, by kind
    for seed in range(args.scenes):
        rng = np.random.default_rng(seed)
        plant = tomato_plant(seed, (rng.uniform(0.60, 0.68), rng.uniform(-0.08, 0.08)))
        cloud = seen_cloud(plant, camera, seed, args.fruit_points)
        t0 = time.perf_counter()
        field = without_fruits(occupancy_from_points(cloud, args.resolution, "plant"), plant.fruits)
        builds.append(time.perf_counter() - t0)
        planner = PickPlanner(profile, Scene(f"plant-{seed}", fruits=plant.fruits, clouds=(field,)))
        reference = PickPlanner(profile, plant.true_scene(f"plant-{seed}"))
        truth = mesh_object(plant.triangles_m)
        here = there = 0
        worst = np.inf
        for f in plant.fruits:
            fruits += 1
            plan, t_cloud, refused = _timed_plan(planner, profile, f.name)
            if refused is not None:
                why[refused] = why.get(refused, 0) + 1
            else:
                plans.append(t_cloud)
                here += 1
                worst = min(worst, mesh_clearance(world, truth, plan.trajectory.waypoints_rad))
            ref, t_truth, _ = _timed_plan(reference, profile, f.name)
            if ref is not None:
                there += 1
                if plan is None:
                    missed.append(f"{f.name} (scene {seed}: {refused})")
                else:
                    paired.append((t_cloud, t_truth))
        reached += here
        truth_reached += there
        clearances.append(worst)
        print(
            f"scene {seed:2d}: {len(cloud):6d} points, model {builds[-1] * 1e3:5.1f} ms, "
            f"{here} of {len(plant.fruits)} fruits on the cloud, {there} on the truth, "
            f"clearance to the true plant {worst * 1e3:6.1f} mm"
        )
    ms = np.array(plans) * 1e3
    both = np.array(paired) * 1e3
    print(
        f"{reached} of {fruits} fruits reached on the cloud, {truth_reached} on the true geometry, in "
        f"{args.scenes} scenes; {len(missed)} the truth reaches and the cloud does not"
    )
    print(
        f"planning on the cloud: median {np.median(ms):.0f} ms, p95 {np.percentile(ms, 95):.0f} ms; on the "
        f"{len(both)} fruits both reach: cloud median {np.median(both[:, 0]):.1f} ms, truth median "
        f"{np.median(both[:, 1]):.1f} ms, ratio {np.median(both[:, 0]) / np.median(both[:, 1]):.2f}"
    )
    print(
        f"model median {np.median(builds) * 1e3:.1f} ms; smallest clearance to the true plants "
        f"{min(clearances) * 1e3:.1f} mm"
    )
    print("not reached on the cloud: " + (", ".join(f"{k} {v}" for k, v in sorted(why.items())) or "none"))
    print("reached on the truth only: " + (", ".join(missed) or "none"))
    return 0


def _timed_plan(planner, profile, fruit: str):
    """(the plan or None, the first answer's seconds, the refusal's kind or None)."""
    t0 = time.perf_counter()
    try:
        plan = planner.plan(profile.home_rad, FruitTarget(fruit), seed=0)
    except PickdError as exc:
        return None, time.perf_counter() - t0, type(exc).__name__
    return plan, time.perf_counter() - t0, None


if __name__ == "__main__":
    raise SystemExit(main())
