"""Smooth motions: blended corners proved free, timed in minimum time along the path
(daemon.core.topp), checked against the paper's eq. 13 on lines and against TOPP-RA (toppra)."""

import numpy as np
import pytest
import toppra
import toppra.algorithm
import toppra.constraint

from daemon.core.pick import FruitTarget, JointTarget, PickPlanner
from daemon.core.scene import Box, Scene
from daemon.core.scenegen import greenhouse_scene
from daemon.core.smooth import blend_corners, build_path, time_smooth
from daemon.core.timing import time_segment
from daemon.core.topp import parameterize
from tests.conftest import dense_min_distance


def _random_polygon(rng, profile, n):
    lo, hi = profile.position_min_rad, profile.position_max_rad
    mid, half = (lo + hi) / 2, (hi - lo) / 4
    return mid + rng.uniform(-1, 1, (n, profile.dof)) * half


def test_a_line_takes_exactly_the_papers_minimum_time(profile):
    rng = np.random.default_rng(1)
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    for _ in range(20):
        wp = _random_polygon(rng, profile, 2)
        timing = parameterize(build_path(wp, np.zeros(2)).grid(0.005), v, a)
        # exact where the switch falls on the grid, within the grid's resolution elsewhere
        assert timing.duration_s == pytest.approx(time_segment(wp[0], wp[1], v, a).duration_s, rel=1e-4)


class _Path(toppra.interpolator.AbstractGeometricPath):
    """Our blended path, as toppra's geometric path (the same geometry for both)."""

    def __init__(self, path):
        self.path = path

    def __call__(self, s, order=0):
        s = np.atleast_1d(s)
        if order == 0:
            return self.path.evaluate(s)[0]
        if order == 1:
            return self.path.evaluate(s)[1]
        return self.path.second_derivative(s)

    @property
    def dof(self):
        return self.path.waypoints_rad.shape[1]

    @property
    def path_interval(self):
        return np.array([0.0, self.path.length])


def test_the_parameterisation_agrees_with_toppra_within_half_a_percent(profile):
    rng = np.random.default_rng(7)
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-v, v])),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-a, a])),
    ]
    for _ in range(8):
        wp = _random_polygon(rng, profile, 4)
        lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        radii = np.concatenate([[0.0], 0.45 * np.minimum(lengths[:-1], lengths[1:]), [0.0]])
        path = build_path(wp, radii)
        ours = parameterize(path.grid(0.002), v, a).duration_s
        grid = np.unique(np.concatenate([np.linspace(0, path.length, 1500), [p.s0 for p in path.pieces]]))
        ref = toppra.algorithm.TOPPRA(constraints, _Path(path), gridpoints=grid, parametrizer="ParametrizeConstAccel")
        theirs = ref.compute_trajectory(0, 0).duration
        assert ours == pytest.approx(theirs, rel=0.005)


def _smooth_plans(profile):
    """Smooth plans over the default scene and generated ones, with their planners."""
    scenes = [None, greenhouse_scene(1), greenhouse_scene(4), greenhouse_scene(9)]
    from daemon.core.scene import default_scene

    for scene in scenes:
        scene = scene or default_scene()
        planner = PickPlanner(profile, scene)
        q = profile.home_rad
        for k, fruit in enumerate(scene.fruits[:3]):
            plan = planner.plan(q, FruitTarget(fruit.name), seed=k)
            yield planner, plan
            q = plan.goal_rad
        yield planner, planner.plan(q, JointTarget(profile.home_rad), seed=11)


def test_smooth_motions_keep_every_bound_are_free_at_rest_at_the_ends_and_never_slower(profile):
    v, a = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    smooth = 0
    for planner, plan in _smooth_plans(profile):
        traj = plan.trajectory
        t = np.linspace(0.0, traj.motion_time_s, max(2000, int(traj.motion_time_s / 0.0005)))
        q, qd, qdd = traj.sample(t)
        assert np.all(np.abs(qd) <= v * (1 + 1e-9)) and np.all(np.abs(qdd) <= a * (1 + 1e-9))
        np.testing.assert_allclose(q[0], plan.start_rad, atol=1e-12)
        np.testing.assert_allclose(q[-1], plan.goal_rad, atol=1e-9)
        assert np.abs(qd[0]).max() < 1e-9 and np.abs(traj.sample([traj.motion_time_s])[1]).max() == 0.0
        d, where = dense_min_distance(planner.world, q[:: max(1, len(q) // 400)], step_deg=0.4)
        assert d >= planner.world.margin_m / 2 - 1e-6, where
        stops = planner._time(plan.waypoints_rad)
        assert traj.motion_time_s <= stops.motion_time_s + 1e-12
        smooth += plan.motion == "smooth" and len(plan.waypoints_rad) > 2
    assert smooth >= 5  # most of them had via points to blend


def test_a_blend_that_would_cut_into_an_obstacle_is_shrunk_until_it_is_free(profile):
    """A corner around a box: the largest blend would clip it, a smaller one does not."""
    from daemon.core.collision import CollisionWorld
    from daemon.core.line_validator import MotionValidator

    home = profile.home_rad
    corner = home + np.radians([120, 0, 0, 0, 0])
    goal = corner + np.radians([0, 80, -80, 0, 0])
    empty = CollisionWorld(profile, Scene("empty"))
    free = MotionValidator(empty)
    wide = blend_corners(np.stack([home, corner, goal]), lambda p: free.check_piece(p).free)
    # a post on the widest blend's TCP path where that path is farthest from the lines' (7.8 cm)
    tcp_blend = empty.kin.tcp(wide.evaluate(np.linspace(0, wide.length, 400))[0])[0]
    lam = np.linspace(0, 1, 200)[:, None]
    lines = np.concatenate([home + lam * (corner - home), corner + lam * (goal - corner)])
    tcp_lines = empty.kin.tcp(lines)[0]
    far = np.argmax([np.linalg.norm(tcp_lines - t, axis=1).min() for t in tcp_blend])
    scene = Scene("corner", boxes=(Box("post", tuple(tcp_blend[far]), (0.01, 0.01, 0.01)),))
    world = CollisionWorld(profile, scene)
    validator = MotionValidator(world)
    assert validator.check(home, corner).free and validator.check(corner, goal).free
    assert not validator.check_piece(next(p for p in wide.pieces if p.blend)).free
    tight = blend_corners(np.stack([home, corner, goal]), lambda p: validator.check_piece(p).free)
    assert 0 <= tight.radii[1] < wide.radii[1]
    if tight.radii[1] > 0:
        assert validator.check_piece(next(p for p in tight.pieces if p.blend)).free
    else:
        assert tight.stops == (1,)
    traj = time_smooth(tight, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
    q, _, _ = traj.sample(np.linspace(0, traj.motion_time_s, 600))
    d, where = dense_min_distance(world, q, step_deg=0.2)
    assert d >= world.margin_m / 2 - 1e-6, where
