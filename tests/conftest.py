import math
from itertools import pairwise

import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.pick import PickPlanner
from daemon.core.scene import default_scene
from mk2spec.robot import default_profile


def pytest_collection_modifyitems(config, items):
    """The long tests first (a stable sort: the rest in their order): xdist's work stealing then
    leaves only short tests for the end, and the two workers finish within one short test."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)


@pytest.fixture(scope="session")
def profile():
    return default_profile()


@pytest.fixture(scope="session")
def scene():
    return default_scene()


@pytest.fixture(scope="session")
def planner(profile, scene):
    return PickPlanner(profile, scene)


def dense_min_distance(world: CollisionWorld, path_rad: np.ndarray, step_deg: float = 0.1) -> tuple[float, str]:
    """Smallest constraint distance over a path sampled so no joint moves more than step_deg
    between samples; returns (distance_m, description of the closest pair)."""
    best, where = math.inf, ""
    step = math.radians(step_deg)
    for a, b in pairwise(path_rad):
        n = max(2, int(math.ceil(np.max(np.abs(b - a)) / step)) + 1)
        for lam in np.linspace(0.0, 1.0, n):
            d = world.distances(a + lam * (b - a))
            i = int(np.argmin(d))
            if d[i] < best:
                best, where = float(d[i]), world.describe(i, d[i]).describe()
    return best, where
