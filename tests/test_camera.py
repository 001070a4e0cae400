"""The simulated depth camera (firmware_sim/camera.py): the pinhole's geometry on a wall at a known
distance, occlusion by what is nearer, the sensor's noise growing with z^2 and its dropouts, the
points back in the base frame, and its command line on a real subprocess."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from firmware_sim.camera import DepthCamera, camera_pose, depth_to_points, render_depth, sensor_effects


def _square(centre, half_m: float, normal_axis: int = 0) -> np.ndarray:
    """Two triangles: a square facing along a base axis."""
    c = np.asarray(centre, dtype=float)
    a, b = [k for k in range(3) if k != normal_axis]
    corners = []
    for da, db in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        p = c.copy()
        p[a] += da * half_m
        p[b] += db * half_m
        corners.append(p)
    return np.array([[corners[0], corners[1], corners[2]], [corners[0], corners[2], corners[3]]])


def test_a_wall_at_one_metre_reads_one_metre_everywhere_the_field_of_view_reaches():
    cam = DepthCamera(noise_at_1m_m=0.0, dropout=0.0)
    pose = camera_pose(0.0, 0.0, 0.5)  # looking along +x, level
    depth = render_depth(cam, pose, _square((1.0, 0.0, 0.5), 5.0))
    assert depth.shape == (480, 848) and np.all(depth == pytest.approx(1.0, abs=1e-9))
    pts = depth_to_points(cam, pose, depth)
    assert np.allclose(pts[:, 0], 1.0)
    # The field of view: the outermost pixel centres at +-tan(87/2 deg) (less half a pixel) to the side.
    half_w = math.tan(math.radians(43.5)) * (1 - 1 / 848)
    assert pts[:, 1].max() == pytest.approx(half_w, rel=1e-6) and pts[:, 1].min() == pytest.approx(-half_w, rel=1e-6)
    assert pts[:, 2].max() == pytest.approx(0.5 + half_w * 479 / 847, rel=1e-6)


def test_what_is_nearer_hides_what_is_behind_it_and_a_turned_camera_sees_elsewhere():
    cam = DepthCamera(noise_at_1m_m=0.0, dropout=0.0)
    pose = camera_pose(0.0, 0.0, 0.0)
    wall = _square((2.0, 0.0, 0.0), 3.0)
    leaf = _square((0.5, 0.0, 0.0), 0.05)
    depth = render_depth(cam, pose, np.vstack([wall, leaf]))
    near = depth < 1.0
    assert depth[240, 424] == pytest.approx(0.5) and depth[0, 0] == pytest.approx(2.0)
    # The leaf's 10 cm at 0.5 m: 0.1 / 0.5 * f pixels across.
    assert near.sum(axis=1).max() == pytest.approx(0.2 * cam.focal_px, abs=2)
    turned = render_depth(cam, camera_pose(0.0, 0.0, 0.0, yaw_deg=180.0), np.vstack([wall, leaf]))
    assert np.all(turned == 0.0)  # both behind it now: no return


def test_noise_grows_with_the_square_of_the_depth_and_dropouts_lose_their_fraction():
    cam = DepthCamera(noise_at_1m_m=0.002, dropout=0.1)
    rng = np.random.default_rng(0)
    for z in (0.5, 2.0):
        ideal = render_depth(cam, camera_pose(0, 0, 0), _square((z, 0.0, 0.0), 10.0))
        noisy = sensor_effects(cam, ideal, rng)
        kept = noisy > 0
        assert kept.mean() == pytest.approx(0.9, abs=0.01)
        assert np.std(noisy[kept] - z) == pytest.approx(0.002 * z * z, rel=0.05)
    far = sensor_effects(cam, render_depth(cam, camera_pose(0, 0, 0), _square((3.5, 0, 0), 10.0)), rng)
    assert np.all(far == 0.0)  # beyond max_range_m: no return


def test_bad_settings_name_the_field_and_the_command_line_writes_the_cloud(tmp_path):
    with pytest.raises(ValueError, match=r"camera\.hfov_deg: 200 outside 10\.0\.\.150\.0"):
        DepthCamera(hfov_deg=200)
    np.save(tmp_path / "wall.npy", _square((1.0, 0.0, 0.0), 2.0))
    run = subprocess.run(
        [sys.executable, "-m", "firmware_sim.camera", str(tmp_path / "wall.npy"), "--pose", "0,0,0,0,0,0"]
        + ["-o", str(tmp_path / "cloud.npy"), "--depth", str(tmp_path / "depth.npy"), "--ideal"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    cloud, depth = np.load(tmp_path / "cloud.npy"), np.load(tmp_path / "depth.npy")
    assert cloud.shape == (848 * 480, 3) and np.allclose(cloud[:, 0], 1.0) and depth.dtype == np.float32
    bad = subprocess.run(
        [sys.executable, "-m", "firmware_sim.camera", str(tmp_path / "wall.npy"), "--pose", "0,0,0", "-o", "x.npy"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and bad.stderr.strip() == "firmware_sim.camera: expected 6 numbers, got 3"


def test_a_generated_plants_fruit_is_picked_on_the_cameras_cloud_clear_of_the_true_leaves(profile):
    """A plant of stems and leaves (daemon/core/plantgen.py) rendered with its fruits (they hide
    what is behind them; their own pixels are taken out, as a detector's segmentation would); the
    cloud, not the plant, is the obstacle; each fruit the planner reaches is reached on a motion
    that, densely sampled with fcl against the true stems and leaves, keeps the margin from them."""
    from daemon.core.collision import CollisionWorld
    from daemon.core.meshes import mesh_clearance, mesh_object
    from daemon.core.occupancy import occupancy_from_points
    from daemon.core.pick import FruitTarget, PickPlanner
    from daemon.core.plantgen import tomato_plant
    from daemon.core.scene import Scene
    from mk2spec.errors import PickdError

    plant = tomato_plant(1, (0.64, 0.0))
    cam = DepthCamera()
    pose = camera_pose(0.05, 0.0, 0.55, pitch_deg=30.0)
    seen = render_depth(cam, pose, np.vstack([plant.triangles_m, plant.fruit_triangles_m()]))
    fruit_px = render_depth(cam, pose, plant.fruit_triangles_m())
    seen[(fruit_px > 0) & (np.abs(seen - fruit_px) < 1e-9)] = 0.0  # the fruits' own pixels
    cloud = depth_to_points(cam, pose, sensor_effects(cam, seen, np.random.default_rng(1)))
    scene = Scene("seen", fruits=plant.fruits, clouds=(occupancy_from_points(cloud, 0.01, "plant"),))
    planner = PickPlanner(profile, scene)
    world = CollisionWorld(profile, Scene("empty"))
    truth = mesh_object(plant.triangles_m)
    reached = 0
    for f in plant.fruits:
        try:
            plan = planner.plan(profile.home_rad, FruitTarget(f.name), seed=0)
        except PickdError:
            continue
        reached += 1
        clearance = mesh_clearance(world, truth, plan.trajectory.waypoints_rad)
        assert clearance >= world.margin_m, (f.name, clearance)
    assert reached == len(plant.fruits) >= 2
