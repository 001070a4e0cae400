"""Clouds as obstacles (issue #31): the occupied voxels, the distance field's bound (never above
the true distance to the voxels' cubes), fcl's OcTree of the same voxels (the reference), the
kernel's capsule bound against fcl, the scene file's [[cloud]] and its readers, and a plan among
a plant given only as points, re-certified by fcl's OcTree."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import fcl
import numpy as np
import pytest

from daemon.core.cloud_io import read_cloud
from daemon.core.collision import CollisionWorld, _octree_object
from daemon.core.edt_kernel import squared_edt
from daemon.core.field_kernel import flatten_fields, segment_cubes, segment_field
from daemon.core.meshes import scene_triangles
from daemon.core.occupancy import FRUIT_SURFACE_M, UPDATE_BRUSH_VOXELS, occupancy_from_points, update_occupancy
from daemon.core.pick import FruitTarget, PickPlanner
from daemon.core.scene import Scene, default_scene, parse_scene
from firmware_sim.camera import DepthCamera, camera_pose, depth_to_points, render_depth, sensor_effects
from mk2spec.errors import InputError, InvalidConfigurationError
from tests.conftest import dense_min_distance


def _true_distance(field, x):
    """Exact distance from points (N, 3) to the union of the occupied cubes (brute force)."""
    c, h = field.occupied_centres_m(), field.resolution_m
    out = []
    for p in np.atleast_2d(x):
        gap = np.maximum(np.abs(p - c) - 0.5 * h, 0.0)
        out.append(np.sqrt((gap * gap).sum(axis=1)).min())
    return np.array(out)


def _blob(seed: int, n: int = 3000):
    rng = np.random.default_rng(seed)
    centre = rng.uniform([0.3, -0.3, 0.2], [0.6, 0.3, 0.6])
    return centre + rng.normal(0.0, 0.05, (n, 3))


@pytest.mark.parametrize("resolution_m", [0.01, 0.02])
def test_the_bound_is_never_above_the_true_distance_and_within_a_voxel_of_it(resolution_m):
    for seed in range(3):
        field = occupancy_from_points(_blob(seed), resolution_m)
        rng = np.random.default_rng(10 + seed)
        x = field.origin_m + rng.uniform(-0.1, 1.1, (400, 3)) * (field.upper_m - field.origin_m)
        lb, true = field.lower_bound_m(x), _true_distance(field, x)
        assert np.all(lb <= true + 1e-9)
        # Within the grid (the cloud and 5 cm around it) within a voxel's diagonal of it.
        near = (true > 0) & np.all((x >= field.origin_m) & (x <= field.upper_m), axis=1)
        assert near.sum() > 200
        assert np.all(true[near] - lb[near] <= math.sqrt(3.0) * resolution_m + 1e-9)


def test_the_compiled_transform_is_scipys_exactly():
    """Squared distances in voxels are integers: ours equals scipy's `distance_transform_edt`
    (squared and rounded) on grids with empty rows, single voxels, sparse and dense ones."""
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(0)
    for shape in [(1, 1, 1), (5, 1, 7), (13, 17, 11), (30, 20, 25), (2, 40, 3)]:
        for p in (0.0, 0.002, 0.05, 0.6):
            occ = rng.random(shape) < p
            occ[tuple(s // 2 for s in shape)] |= not occ.any()  # one voxel alone (scipy's needs one)
            assert np.array_equal(squared_edt(occ), np.round(distance_transform_edt(~occ) ** 2)), (shape, p)


def _overlap(f, g) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
    """The index slices of the voxels two grids of one resolution both hold, in each."""
    lo = np.maximum(f.origin_m, g.origin_m)
    hi = np.minimum(f.upper_m, g.upper_m)
    n = np.round((hi - lo) / f.resolution_m).astype(int)
    fo, go = (np.round((lo - x.origin_m) / f.resolution_m).astype(int) for x in (f, g))
    return tuple(slice(o, o + k) for o, k in zip(fo, n, strict=True)), tuple(
        slice(o, o + k) for o, k in zip(go, n, strict=True)
    )


def _pushed(points: np.ndarray, fraction: float, shift_m) -> np.ndarray:
    """A leaf pushed: the highest `fraction` of the points moved by `shift_m`."""
    out = points.copy()
    top = np.argsort(-points[:, 2])[: int(len(points) * fraction)]
    out[top] += shift_m
    return out


def test_an_update_is_never_above_a_builds_field_and_equals_it_near_what_changed():
    """A frame with a tenth of the cloud pushed 2 cm (voxels added and freed) on the same grid:
    the same occupied voxels as a build from it, the field nowhere above the build's (the true
    distance), equal to it within the brush around each added voxel where the build's nearest
    voxel is that close (or to the old field, where that is lower); an unchanged frame leaves the
    field exact; a point outside the grid makes it a build."""
    h = 0.01
    cloud = _blob(8, 6000)
    field = occupancy_from_points(cloud, h, "leaf")
    frame = _pushed(cloud, 0.1, [0.0, 0.02, 0.0])
    upd, built = update_occupancy(field, frame), occupancy_from_points(frame, h, "leaf")
    assert upd.shape == field.shape and np.array_equal(upd.origin_m, field.origin_m)
    added = upd.occupied & ~field.occupied
    assert added.sum() > 50 and (field.occupied & ~upd.occupied).sum() > 0 and not upd.exact
    # the build's grid is the new cloud's box and its pad: compare on the voxels both grids hold
    a, b = _overlap(upd, built)
    assert np.array_equal(upd.occupied[a], built.occupied[b]) and upd.occupied_count == built.occupied_count
    assert np.all(upd.distance_m[a] <= built.distance_m[b])
    r = UPDATE_BRUSH_VOXELS
    near = np.zeros(field.shape, dtype=bool)
    for i, j, k in np.argwhere(added):
        near[max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1, max(0, k - r) : k + r + 1] = True
    # Near an added voxel the update is the build's field where the old one is not lower (a
    # freed voxel's old distances stay: a bound still, and the next build lifts them).
    true = built.distance_m[b]
    close = near[a] & (true <= r * h * (1 - 1e-6))
    kept = np.minimum(field.distance_m[a], true)
    assert close.sum() > 500 and np.array_equal(upd.distance_m[a][close], kept[close])
    x = upd.origin_m + np.random.default_rng(8).uniform(0, 1, (300, 3)) * (upd.upper_m - upd.origin_m)
    assert np.all(upd.lower_bound_m(x) <= _true_distance(upd, x) + 1e-9)
    same = update_occupancy(field, cloud)
    assert same.exact and np.array_equal(same.distance_m, field.distance_m)
    far = update_occupancy(field, np.vstack([cloud, [[2.0, 0.0, 0.5]]]))
    assert far.exact and far.shape != field.shape and far.occupied_count == field.occupied_count + 1


def test_fcl_octree_of_the_voxels_measures_the_true_distance():
    field = occupancy_from_points(_blob(4), 0.015)
    tree = _octree_object(field)
    req = fcl.DistanceRequest()
    rng = np.random.default_rng(4)
    x = field.origin_m + rng.uniform(-0.3, 1.3, (150, 3)) * (field.upper_m - field.origin_m)
    true = _true_distance(field, x)
    for p, t in zip(x, true, strict=True):
        if t <= 1e-3:
            continue  # inside or touching: fcl reports a collision, not a distance
        ball = fcl.CollisionObject(fcl.Sphere(1e-4), fcl.Transform(p))
        assert fcl.distance(ball, tree, req, fcl.DistanceResult()) + 1e-4 == pytest.approx(t, abs=1e-6)


def _segments_beside(seed: int, resolution_m: float, pad_m: float):
    """A blob's field, its flat arrays for the kernel, fcl's OcTree of it, a generator, and the
    box (the grid and pad_m around it) segments are drawn in."""
    field = occupancy_from_points(_blob(seed), resolution_m)
    flat, occ, meta = flatten_fields([field])
    return (
        field,
        (flat, occ, meta),
        _octree_object(field),
        np.random.default_rng(seed),
        field.origin_m - pad_m,
        field.upper_m + pad_m,
    )


def _rod(a, b):
    """The segment a -> b as fcl's capsule of radius 0.1 mm (and its length)."""
    length = float(np.linalg.norm(b - a))
    z = (b - a) / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    xa = np.cross(helper, z)
    xa /= np.linalg.norm(xa)
    rot = np.column_stack([xa, np.cross(z, xa), z])
    return fcl.CollisionObject(fcl.Capsule(1e-4, length), fcl.Transform(rot, 0.5 * (a + b)))


def test_the_cubes_exact_distance_from_a_segment_is_exact_and_capped():
    """segment_cubes (what the kernel reads where the field's bound is inside the margin): 300
    segments near and through a cloud. Near ones: never above the distance to the cubes sampled
    along the segment at 4001 points, and within half that spacing below it; never above fcl's
    OcTree distance (the reference: its GJK reads up to ~8 um more here) and within 10 um of it.
    Farther than the cap: the cap. In contact: 0. Never below the field's bound."""
    field, (flat, occ, meta), tree, rng, lo, hi = _segments_beside(6, 0.01, 0.05)
    req = fcl.DistanceRequest()
    centres, half = field.occupied_centres_m(), 0.5 * field.resolution_m
    near = capped = 0
    for _ in range(300):
        a = rng.uniform(lo, hi)
        b = a + rng.normal(0.0, 0.06, 3)
        exact = segment_cubes(a, b, occ, meta, 0, 0.03)
        d = fcl.distance(_rod(a, b), tree, req, fcl.DistanceResult()) + 1e-4
        if d <= 1e-4:
            assert exact < 1e-6
            continue
        assert exact >= segment_field(a, b, flat, meta, 0, 0.05) - 1e-9 or exact == 0.03
        if d >= 0.03 + 1e-5:
            capped += 1
            assert exact == 0.03
            continue
        near += 1
        pts = a + np.linspace(0.0, 1.0, 4001)[:, None] * (b - a)
        close = centres[np.linalg.norm(centres - 0.5 * (a + b), axis=1) < 0.5 * np.linalg.norm(b - a) + 0.05]
        gaps = np.maximum(np.abs(pts[:, None, :] - close[None, :, :]) - half, 0.0)
        sampled = float(np.sqrt((gaps * gaps).sum(axis=2)).min())
        spacing = float(np.linalg.norm(b - a)) / 4000
        assert exact <= sampled + 1e-9 and sampled - exact <= 0.5 * spacing + 1e-9
        assert exact <= d + 1e-9 and d - exact <= 1e-5
    assert near > 50 and capped > 50, (near, capped)


def test_the_kernels_axis_bound_is_never_above_fcls_distance_of_the_segment():
    field, (flat, _, meta), tree, rng, lo, hi = _segments_beside(5, 0.015, 0.15)
    req = fcl.DistanceRequest()
    checked = 0
    for _ in range(300):
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        length = float(np.linalg.norm(b - a))
        if length < 1e-3:
            continue
        lb = segment_field(a, b, flat, meta, 0, 0.05)
        d = fcl.distance(_rod(a, b), tree, req, fcl.DistanceResult())
        if d <= 0:
            assert lb < 1e-9  # in contact: the bound must not say free
            continue
        checked += 1
        assert lb <= d + 1e-4 + 1e-9
        if d < 0.05:  # near: within a voxel and a sample's spacing of it
            assert d - lb <= (math.sqrt(3.0) + 0.5) * field.resolution_m + 1e-4
    assert checked > 100


def test_bad_clouds_are_refused_naming_the_field_the_value_and_the_limit():
    with pytest.raises(InputError, match=r"plant: resolution_m 0\.2 outside 0\.005\.\.0\.05 m"):
        occupancy_from_points(_blob(0), 0.2, "plant")
    bad = _blob(0, 10)
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match=r"plant: point 3 is not finite"):
        occupancy_from_points(bad, 0.01, "plant")
    bad[3, 1] = 1e30
    with pytest.raises(InputError, match=r"plant: point 3 \[.*1e\+30.*\] is beyond 1000 m of the base"):
        occupancy_from_points(bad, 0.01, "plant")
    with pytest.raises(InputError, match=r"plant: expected N x 3 points in metres, got an array of shape \(4, 2\)"):
        occupancy_from_points(np.zeros((4, 2)), 0.01, "plant")
    with pytest.raises(InputError, match=r"plant: the cloud spans .* voxels at 5 mm \(limit 32000000\); crop it"):
        occupancy_from_points(np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 2.0]]), 0.005, "plant")


def _prism_surface(prism, spacing_m: float) -> np.ndarray:
    """Points on a prism's side walls and its top and bottom, no farther apart than spacing_m."""
    ring = np.array(prism.polygon_m)
    zs = np.arange(prism.z_min_m, prism.z_max_m + 1e-9, spacing_m)
    pts = []
    for p, q in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        n = max(2, int(math.ceil(np.linalg.norm(q - p) / spacing_m)) + 1)
        for s in np.linspace(0.0, 1.0, n):
            xy = p + s * (q - p)
            pts += [(xy[0], xy[1], z) for z in zs]
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing_m), np.arange(lo[1], hi[1], spacing_m))
    inside = np.column_stack([gx.ravel(), gy.ravel()])
    left = [
        (q[0] - p[0]) * (inside[:, 1] - p[1]) - (q[1] - p[1]) * (inside[:, 0] - p[0])
        for p, q in zip(ring, np.roll(ring, -1, axis=0), strict=True)
    ]
    inside = inside[np.all(np.array(left) >= 0, axis=0)]  # left of every edge of the ccw ring
    for z in (prism.z_min_m, prism.z_max_m):
        pts += [(x, y, z) for x, y in inside]
    return np.array(pts)


def test_a_pick_among_plants_given_only_as_points_is_certified_by_fcls_octree(profile, tmp_path):
    """The default scene's plants as clouds of their surfaces (an .npy file beside the scene), no
    prisms: the planner reaches a fruit and its own re-certification with fcl's OcTree passes; the
    path densely sampled with fcl keeps the margin."""
    base = default_scene()
    cloud = np.vstack([_prism_surface(p, 0.006) for p in base.prisms])
    np.save(tmp_path / "plants.npy", cloud)
    data = base.to_dict()
    data["obstacle"] = []
    data["cloud"] = [{"name": "plants", "file": "plants.npy", "resolution_m": 0.01}]
    scene = parse_scene(data, str(tmp_path / "scene.toml"))
    assert len(scene.clouds) == 1 and scene.prisms == () and scene.clouds[0].points == len(cloud)
    planner = PickPlanner(profile, scene)
    plan = planner.plan(profile.home_rad, FruitTarget("tomato-2"), seed=0)
    world = CollisionWorld(profile, scene)
    d, where = dense_min_distance(world, plan.trajectory.waypoints_rad, step_deg=0.25)
    assert d >= world.margin_m - 1e-9, where


def test_a_scene_with_a_cloud_round_trips_through_its_dict_to_the_same_voxels():
    field_scene = parse_scene({"name": "s", "cloud": [{"name": "leaf", "points": _blob(6).tolist()}]}, "s.toml")
    again = parse_scene(field_scene.to_dict(), "again.toml")
    a, b = field_scene.clouds[0], again.clouds[0]
    assert a.name == b.name == "leaf" and a.resolution_m == b.resolution_m == 0.015
    assert np.array_equal(a.origin_m, b.origin_m) and np.array_equal(a.occupied, b.occupied)
    assert again.cloud_names == ("cloud leaf",)
    with pytest.raises(InputError, match=r"cloud\[0\] \(leaf\): give exactly one of 'file'"):
        parse_scene({"cloud": [{"name": "leaf"}]}, "s.toml")
    assert Scene().clouds == ()
    with pytest.raises(InputError, match=r"cloud\[0\] \(leaf\)\.file: a scene sent to pickd carries its clouds"):
        parse_scene({"cloud": [{"name": "leaf", "file": "/etc/passwd.npy"}]}, "scene", files=False)


def test_ply_and_pcd_files_in_ascii_and_binary_give_their_points(tmp_path):
    pts = np.random.default_rng(7).uniform(-1, 1, (50, 3)).astype(np.float32)
    head = "ply\nformat {} 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\n"
    head += "property uchar red\nend_header\n"
    (tmp_path / "a.ply").write_text(head.format("ascii") + "".join(f"{x} {y} {z} 7\n" for x, y, z in pts))
    rows = np.zeros(50, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
    rows["x"], rows["y"], rows["z"] = pts.T
    (tmp_path / "b.ply").write_bytes(head.format("binary_little_endian").encode() + rows.tobytes())
    pcd = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 50\nHEIGHT 1\nPOINTS 50\nDATA {}\n"
    (tmp_path / "c.pcd").write_text(pcd.format("ascii") + "".join(f"{x} {y} {z}\n" for x, y, z in pts))
    (tmp_path / "d.pcd").write_bytes(pcd.format("binary").encode() + pts.astype("<f4").tobytes())
    for name in ("a.ply", "b.ply", "c.pcd", "d.pcd"):
        assert np.allclose(read_cloud(tmp_path / name), pts, atol=1e-6), name
    (tmp_path / "e.xyz").write_text("0 0 0\n")
    with pytest.raises(InputError, match=r"e\.xyz: unknown format '\.xyz' \(\.npy, \.ply or \.pcd\)"):
        read_cloud(tmp_path / "e.xyz")
    with pytest.raises(InputError, match=r"missing\.npy: file not found"):
        read_cloud(tmp_path / "missing.npy")


def test_pickctl_plans_a_cycle_among_a_cloud_file_as_among_prisms(tmp_path):
    """`pickctl plan --cycle --scene S --cloud C --json`: the scene's plants given only as a cloud
    file (the fruit that clears the voxels by the margin), the same JSON as a prism scene's
    cycle; a cloud that is not there is a one-line error, exit 2; --daemon refuses --cloud."""
    base = default_scene()
    np.save(tmp_path / "plants.npy", np.vstack([_prism_surface(p, 0.006) for p in base.prisms]))
    fruit = base.fruit("tomato-2")
    (tmp_path / "row.toml").write_text(
        'name = "row"\n[[fruit]]\nname = "tomato-2"\n'
        f"position = {list(fruit.position_m)}\nradius = {fruit.radius_m}\n"
        f"[drop]\nposition = {list(base.drop.position_m)}\n"
    )
    cli = [sys.executable, "-m", "daemon.cli.main", "plan", "--cycle", "--json", "--scene", str(tmp_path / "row.toml")]
    run = subprocess.run([*cli, "--cloud", str(tmp_path / "plants.npy")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    d = json.loads(run.stdout)
    prisms = subprocess.run(
        [sys.executable, "-m", "daemon.cli.main", "plan", "--cycle", "--json"], capture_output=True, text=True
    )
    assert set(d) == set(json.loads(prisms.stdout)) and d["sequence"] == ["tomato-2"]
    assert d["seconds_per_fruit"] == pytest.approx(d["cycle_time_s"])
    missing = subprocess.run([*cli, "--cloud", str(tmp_path / "nope.npy")], capture_output=True, text=True)
    assert missing.returncode == 2 and missing.stderr.strip().endswith("nope.npy: file not found")
    assert len(missing.stderr.strip().splitlines()) == 1
    daemon = subprocess.run(
        [sys.executable, "-m", "daemon.cli.main", "plan", "--to-fruit", "x", "--daemon", "--cloud", "c.npy"],
        capture_output=True,
        text=True,
    )
    assert daemon.returncode == 2 and "--cloud --daemon" in daemon.stderr


def test_a_pick_planned_on_what_the_camera_saw_clears_the_true_plants(profile):
    """The default scene's plants rendered by the simulated depth camera (noise growing with z^2,
    dropouts) from the cart, looking down at them; the cloud it returns, not the prisms, is the
    obstacle; the returned motion, densely sampled with fcl against the true prisms (the mesh
    the camera rendered), keeps the margin."""
    base = default_scene()
    cam = DepthCamera()
    pose = camera_pose(0.05, 0.0, 0.55, pitch_deg=30.0)
    ideal = render_depth(cam, pose, scene_triangles(Scene("plants", base.prisms)))
    depth = sensor_effects(cam, ideal, np.random.default_rng(3))
    cloud = depth_to_points(cam, pose, depth)
    assert len(cloud) > 50_000
    seen = Scene("seen", (), base.boxes, base.fruits, drop=base.drop, clouds=(occupancy_from_points(cloud, 0.01),))
    plan = PickPlanner(profile, seen).plan(profile.home_rad, FruitTarget("tomato-2"), seed=0)
    truth = CollisionWorld(profile, Scene("truth", base.prisms, base.boxes))
    d, where = dense_min_distance(truth, plan.trajectory.waypoints_rad, step_deg=0.25)
    assert d >= truth.margin_m, where


def _plants_as_points(profile) -> tuple[Scene, CollisionWorld]:
    """The default scene's plants as one cloud of their surfaces (10 mm voxels), its fruits."""
    base = default_scene()
    field = occupancy_from_points(np.vstack([_prism_surface(p, 0.006) for p in base.prisms]), 0.01, "plants")
    scene = Scene("points", fruits=base.fruits, clouds=(field,))
    return scene, CollisionWorld(profile, scene)


def test_a_swollen_capsules_collision_tells_fcls_distance_from_a_claim(profile):
    """clear_at_placed (what re-certification asks of a cloud): at 500 random configurations, near the
    plants, 'farther than t' is fcl's OcTree distance > t, for t 1 mm either side of it."""
    _, world = _plants_as_points(profile)
    rng = np.random.default_rng(11)
    cloud = np.flatnonzero(world.cloud_constraints)
    asked = 0
    for _ in range(500):
        q = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        d = world.distances(q, cloud)
        near = cloud[(d > 0.002) & (d < 0.1)]
        if near.size == 0:
            continue
        dn = d[(d > 0.002) & (d < 0.1)]
        assert world.clear_at_placed(near, dn - 1e-3) == [True] * len(near)
        assert world.clear_at_placed(near, dn + 1e-3) == [False] * len(near)
        asked += len(near)
    assert asked > 80


def test_re_certification_on_a_cloud_checks_the_kernels_claims_by_collision_and_catches_a_false_one(profile):
    """The pick's motions on the plants as points: every certificate confirmed with the kernel's
    claims as with fcl's own distances, the claims' way with a tenth of fcl's distance queries or
    fewer (against the OcTree). A line through a plant with a certificate of its two ends and claims of 1 m: fcl's
    collision refutes the claims, its distances put the line inside the margin."""
    from daemon.core.line_validator import Curve
    from daemon.core.monitor import curves_ahead

    scene, world = _plants_as_points(profile)
    planner = PickPlanner(profile, scene)
    plan = planner.plan(profile.home_rad, FruitTarget("tomato-2"), seed=0)
    ref = planner.reference
    by_claims = by_distances = 0  # fcl's distance queries against the OcTree
    for _, curve in curves_ahead(plan.trajectory):
        check, lams, used, claimed = planner.validator.claimed_certificate(curve)
        assert check.free
        others = int(used[:, ~ref.world.cloud_constraints].sum())  # the capsule pairs: distances both ways
        before = ref.world.n_distance_calls
        assert ref.confirm(curve, lams, used, claimed).free
        by_claims += ref.world.n_distance_calls - before - others
        before = ref.world.n_distance_calls
        assert ref.confirm(curve, lams, used).free
        by_distances += ref.world.n_distance_calls - before - others
    assert by_distances > 10 and by_claims <= 0.1 * by_distances, (by_claims, by_distances)
    a = profile.home_rad
    through = np.array(plan.trajectory.waypoints_rad[-1])  # the grasp of tomato-2, among the plants
    curve = Curve.line(a, a + 2.0 * (through - a))
    ends = np.array([0.0, 1.0])
    used = np.ones((2, len(world.constraints)), dtype=bool)
    refuted = ref.confirm(curve, ends, used, np.ones((2, len(world.constraints))))
    assert not refuted.free and "cloud plants" in refuted.contact.describe()


def _sphere_surface(centre_m, radius_m: float, n: int = 2000) -> np.ndarray:
    u = np.random.default_rng(3).normal(size=(n, 3))
    return np.asarray(centre_m) + radius_m * u / np.linalg.norm(u, axis=1, keepdims=True)


def test_a_clouds_fruit_voxels_are_no_obstacle_to_the_fruits_own_grasp(profile):
    """The default scene's plants and tomato-2 itself as points (a camera that saw the fruit):
    the scene takes the voxels a point of the fruit's surface can fall in out of the cloud (none
    left within its radius, 5 mm and half a voxel's diagonal, the plants' voxels beyond kept), so
    the grasp plans; the cloud as the camera gave it, fruit and all, puts the grasp in collision."""
    base = default_scene()
    fruit = base.fruit("tomato-2")
    pts = np.vstack(
        [*(_prism_surface(p, 0.006) for p in base.prisms), _sphere_surface(fruit.position_m, fruit.radius_m)]
    )
    data = {**base.to_dict(), "obstacle": [], "cloud": [{"name": "seen", "points": pts.tolist(), "resolution_m": 0.01}]}
    scene = parse_scene(data, "seen.toml")
    field, raw = scene.clouds[0], occupancy_from_points(pts, 0.01, "seen")
    reach = fruit.radius_m + FRUIT_SURFACE_M + 0.5 * math.sqrt(3.0) * 0.01
    near = lambda f: np.linalg.norm(f.occupied_centres_m() - fruit.position_m, axis=1)  # noqa: E731
    assert near(raw).min() < fruit.radius_m and near(field).min() > reach
    assert field.occupied_count == raw.occupied_count - int((near(raw) <= reach).sum()) and field.points == len(pts)
    plan = PickPlanner(profile, scene).plan(profile.home_rad, FruitTarget("tomato-2"), seed=0)
    assert plan.trajectory.motion_time_s > 0
    with pytest.raises(InvalidConfigurationError, match=r"cloud seen"):
        PickPlanner(profile, Scene("raw", fruits=base.fruits, clouds=(raw,))).plan(
            profile.home_rad, FruitTarget("tomato-2")
        )
