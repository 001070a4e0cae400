import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.line_validator import MotionValidator
from daemon.core.scene import parse_scene
from tests.conftest import dense_min_distance


@pytest.fixture(scope="module")
def validator(planner):
    return planner.validator


def _valid_pairs(validator, profile, rng, n, span_rad):
    out = []
    while len(out) < n:
        a = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        b = np.clip(a + rng.uniform(-span_rad, span_rad, 5), profile.position_min_rad, profile.position_max_rad)
        if validator.is_state_valid(a) and validator.is_state_valid(b):
            out.append((a, b))
    return out


def test_lines_reported_free_are_free_under_dense_sampling(validator, profile):
    rng = np.random.default_rng(2)
    free = 0
    for a, b in _valid_pairs(validator, profile, rng, 40, 1.0):
        res = validator.check(a, b)
        if not res.free:
            continue
        d, where = dense_min_distance(validator.world, np.stack([a, b]), step_deg=0.1)
        assert d >= validator.certified_m - 1e-9, where
        free += 1
        if free == 8:
            break
    assert free == 8


def test_blocked_lines_name_a_real_close_approach(validator, profile):
    rng = np.random.default_rng(4)
    blocked = 0
    for a, b in _valid_pairs(validator, profile, rng, 60, 2.0):
        res = validator.check(a, b)
        if res.free:
            continue
        q = a + res.lambda_contact * (b - a)
        d = validator.world.distances(q)
        assert np.min(d) < validator.margin_m + 1e-3
        # the kernel's distance: a lower bound of fcl's, equal to it within 1 mm
        assert np.min(d) - 1e-3 <= res.contact.distance_m <= np.min(d) + 1e-9
        # Everything before the blocking point is certified.
        d_before, _ = dense_min_distance(validator.world, np.stack([a, a + res.lambda_free * (b - a)]), step_deg=0.5)
        assert d_before >= validator.certified_m - 1e-9
        blocked += 1
    assert blocked > 5


def test_a_thin_plate_between_two_samples_is_caught(profile):
    # A 5 mm plate the gripper would sweep through: both ends are clear, the line is not.
    scene = parse_scene(
        {
            "obstacle": [
                {"name": "plate", "polygon": [[0.3, 0.3], [0.9, 0.3], [0.9, 0.305], [0.3, 0.305]], "z": [-0.2, 0.4]}
            ]
        }
    )
    v = MotionValidator(CollisionWorld(profile, scene))
    a, b = np.radians([0, -90, 90, 90, 0]), np.radians([60, -90, 90, 90, 0])
    assert v.is_state_valid(a) and v.is_state_valid(b)
    res = v.check(a, b)
    assert not res.free and res.contact.other == "obstacle 'plate'"
    assert 0 < res.lambda_free < 0.6


def test_invalid_start_is_blocked_at_zero(validator, profile):
    q = np.radians([0, 0, 0, 180, 0])  # folded wrist: self-collision
    res = validator.check(q, profile.home_rad)
    assert not res.free and res.lambda_free == 0.0 and res.contact.other.startswith("the robot's")
