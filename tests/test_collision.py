import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.scene import Box, Prism, Scene, parse_scene
from mk2spec.errors import InputError, InvalidConfigurationError


def test_distances_to_a_box_match_hand_computation(profile):
    # All zeros: wrist on the x axis from 0.70 to 0.85 m (r 0.04), gripper up from (0.85, 0, 0) (r 0.035).
    scene = Scene("wall", boxes=(Box("wall", (1.0, 0.0, 0.06), (0.1, 0.5, 0.5)),))
    world = CollisionWorld(profile, scene)
    d = dict(
        zip(
            [(world.capsule_names[c.capsule], c.self_pair) for c in world.constraints],
            world.distances(np.zeros(5)),
            strict=True,
        )
    )
    assert d[("wrist", False)] == pytest.approx(0.95 - 0.85 - 0.04, abs=1e-6)
    assert d[("gripper", False)] == pytest.approx(0.95 - 0.85 - 0.035, abs=1e-6)
    assert world.contact(np.zeros(5)) is None


def test_contact_names_the_link_and_the_obstacle(profile):
    scene = parse_scene(
        {
            "obstacle": [
                {"name": "stem", "polygon": [[0.3, -0.02], [0.34, -0.02], [0.34, 0.02], [0.3, 0.02]], "z": [-0.5, 0.5]}
            ]
        }
    )
    world = CollisionWorld(profile, scene)
    contact = world.contact(np.zeros(5))  # the upper arm runs through the stem
    assert contact.link == "upper arm" and contact.other == "obstacle 'stem'" and contact.distance_m < 0
    with pytest.raises(
        InvalidConfigurationError,
        match=r"start \[0.00, 0.00, 0.00, 0.00, 0.00\] deg is in collision: "
        r"upper arm collides with obstacle 'stem'",
    ):
        world.require_valid(np.zeros(5), "start")


def test_margin_violation_is_reported_with_its_size(profile):
    scene = Scene("wall", boxes=(Box("wall", (0.98, 0.0, 0.06), (0.1, 0.5, 0.5)),))  # face at x = 0.93 m
    world = CollisionWorld(profile, scene, margin_m=0.05)
    assert (
        world.contact(np.zeros(5)).describe() == "wrist is 40.0 mm from obstacle 'wall', inside the 50 mm safety margin"
    )


def test_self_collision_of_a_folded_wrist(profile):
    # theta4 = 180 folds the wrist back over the forearm: its end is 0.08 m from the upper arm's end.
    world = CollisionWorld(profile, Scene("empty"))
    q = np.radians([0, 0, 0, 180, 0])
    d = world.distances(q)
    hits = {
        (world.capsule_names[c.capsule], world.capsule_names[c.other])
        for c, di in zip(world.constraints, d, strict=True)
        if c.self_pair and di < 0
    }
    assert ("upper arm", "wrist") in hits and ("forearm", "gripper") in hits
    assert world.contact(q).other.startswith("the robot's")


def test_neighbours_are_not_checked_against_each_other(profile):
    world = CollisionWorld(profile, Scene("empty"))
    pairs = {(c.capsule, c.other) for c in world.constraints if c.self_pair}
    assert all(b - a >= 2 for a, b in pairs) and len(pairs) == 10


def test_obstacle_through_the_fixed_base_is_refused(profile):
    scene = Scene("bad", boxes=(Box("crate", (0.0, 0.0, -0.2), (0.3, 0.3, 0.1)),))
    with pytest.raises(InputError, match="obstacle 'crate' intersects the robot's base column"):
        CollisionWorld(profile, scene)


def _points_prism_distance(p: np.ndarray, prism: Prism) -> np.ndarray:
    """The distance of each point (k, 3) to the prism: to its polygon's nearest edge in xy (0
    inside it, the ring counter-clockwise), combined with the distance outside its z range."""
    ring = np.array(prism.polygon_m)
    a, ab = ring, np.roll(ring, -1, axis=0) - ring  # (e, 2) each
    rel = p[:, None, :2] - a[None]  # (k, e, 2)
    t = np.clip(np.einsum("kej,ej->ke", rel, ab) / np.einsum("ej,ej->e", ab, ab), 0, 1)
    d_xy = np.min(np.linalg.norm(rel - t[..., None] * ab[None], axis=2), axis=1)
    cross = ab[None, :, 0] * rel[..., 1] - ab[None, :, 1] * rel[..., 0]
    d_xy = np.where(np.all(cross >= 0, axis=1), 0.0, d_xy)
    d_z = np.maximum(0.0, np.maximum(prism.z_min_m - p[:, 2], p[:, 2] - prism.z_max_m))
    return np.hypot(d_xy, d_z)


def test_prism_distances_agree_with_a_reference(profile, scene):
    """fcl's convex prism against point-to-prism distances along each capsule's axis."""
    world = CollisionWorld(profile, Scene("plants", prisms=scene.prisms))
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        q = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        rot, pos = world.kin.frames(q)
        d = world.distances(q)
        for c, dist in zip(world.constraints, d, strict=True):
            if c.self_pair:
                continue
            cap = profile.capsules[c.capsule]
            ends = [pos[0, cap.frame] + rot[0, cap.frame] @ e for e in (cap.from_m, cap.to_m)]
            pts = ends[0] + np.linspace(0, 1, 400)[:, None] * (ends[1] - ends[0])
            ref = float(_points_prism_distance(pts, scene.prisms[c.other]).min()) - cap.radius_m
            if ref > 0.002:
                assert dist == pytest.approx(ref, abs=1e-3)
                checked += 1
            elif ref < -0.002:
                assert dist < 0
    assert checked > 100
