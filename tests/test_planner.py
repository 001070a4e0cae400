import math
import re

import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.pick import CartesianTarget, FruitTarget, JointTarget, PickPlanner
from daemon.core.plan import AcaSettings, remove_waypoints
from daemon.core.scene import Box, Scene
from daemon.core.scenegen import aisle_scene, greenhouse_scene
from mk2spec.errors import InputError, InvalidConfigurationError, NoPathError
from tests.conftest import dense_min_distance
from tests.support.hogs import cpu_hogs


def _assert_dense_free(planner, path):
    d, where = dense_min_distance(planner.world, path, step_deg=0.1)
    assert d >= planner.validator.certified_m - 1e-9, where


@pytest.mark.parametrize("fruit", ["tomato-1", "tomato-2", "tomato-3"])
def test_default_scene_picks_are_free_under_dense_sampling(planner, profile, fruit):
    plan = planner.plan(profile.home_rad, FruitTarget(fruit), seed=0)
    wp = plan.waypoints_rad
    assert np.allclose(wp[0], profile.home_rad)
    tcp, approach = planner.world.kin.tcp(wp[-1])
    assert np.allclose(tcp[0], planner.scene.fruit(fruit).position_m, atol=1e-9)
    assert abs(approach[0, 2]) < 1e-9  # horizontal approach
    _assert_dense_free(planner, wp)
    stops = planner.plan(profile.home_rad, FruitTarget(fruit), seed=0, motion="stops").trajectory
    assert stops.motion_time_s == pytest.approx(sum(s.duration_s for s in stops.segments) + 0.2 * (len(wp) - 2))
    traj = plan.trajectory  # smooth (the default): never slower than stopping, and free itself
    assert plan.motion == "smooth" and traj.motion_time_s <= stops.motion_time_s + 1e-12
    q, _, _ = traj.sample(np.linspace(0.0, traj.motion_time_s, 600))
    _assert_dense_free(planner, q)
    assert plan.planning_time_s > 0 and plan.timing_time_s > 0


def test_tomato_1_needs_a_detour_around_plant_a(planner, profile):
    goal = planner.goal_for(profile.home_rad, FruitTarget("tomato-1"))
    direct = planner.validator.check(profile.home_rad, goal)
    assert not direct.free and "plant-a" in direct.contact.other
    plan = planner.plan(profile.home_rad, FruitTarget("tomato-1"), seed=0)
    assert len(plan.waypoints_rad) >= 3


@pytest.mark.parametrize("seed", [1, 4, 9, 16])
def test_generated_scenes_fruit_after_fruit(profile, seed):
    scene = greenhouse_scene(seed)
    planner = PickPlanner(profile, scene)
    q = profile.home_rad
    for fruit in scene.fruits[:3]:
        plan = planner.plan(q, FruitTarget(fruit.name), seed=seed)
        _assert_dense_free(planner, plan.waypoints_rad)
        q = plan.goal_rad


def test_deterministic_per_seed(profile, scene):
    a = PickPlanner(profile, scene).plan(profile.home_rad, FruitTarget("tomato-3"), seed=5)
    planner = PickPlanner(profile, scene)
    b = planner.plan(profile.home_rad, FruitTarget("tomato-3"), seed=5)
    assert np.array_equal(a.waypoints_rad, b.waypoints_rad)
    _assert_dense_free(planner, a.waypoints_rad)


def test_later_queries_are_answered_from_the_lines_of_earlier_ones(profile):
    """Experience: a planner that has answered the picks of an aisle scene once answers them again
    with fewer line checks (routes through its earlier certified lines), never slower for its
    first answer, and every answer still free under dense sampling; without reuse, the second
    pass searches as the first did."""
    scene = aisle_scene(1)
    settings = AcaSettings(optimize_rounds=0)
    warm, cold = (
        PickPlanner(profile, scene, settings=settings),
        PickPlanner(profile, scene, settings=settings, reuse=False),
    )
    names = [f.name for f in scene.fruits]
    pairs = [(None, n) for n in names] + list(zip(names, names[1:], strict=False))
    for planner in (warm, cold):
        for a, b in pairs:
            start = profile.home_rad if a is None else planner.goal_for(profile.home_rad, FruitTarget(a))
            planner.plan(start, FruitTarget(b), seed=0)
    assert warm.experience.n >= 2 and cold.experience is None
    fewer = 0
    for a, b in pairs:
        start = profile.home_rad if a is None else warm.goal_for(profile.home_rad, FruitTarget(a))
        again = warm.plan(start, FruitTarget(b), seed=1)
        fresh = cold.plan(start, FruitTarget(b), seed=1)
        assert (
            fresh.line_checks
            == PickPlanner(profile, scene, settings=settings, reuse=False)
            .plan(start, FruitTarget(b), seed=1)
            .line_checks
        )  # no state carried without reuse
        _assert_dense_free(warm, again.trajectory.sample(np.linspace(0, again.trajectory.motion_time_s, 400))[0])
        fewer += again.line_checks < fresh.line_checks
    assert fewer >= len(pairs) // 2


def test_goal_nearest_the_start_is_chosen(planner, profile):
    target = FruitTarget("tomato-2")
    goal = planner.goal_for(profile.home_rad, target)
    sols = [
        s.q_rad
        for s in planner.ik.solve(planner.scene.fruit("tomato-2").position_m)
        if planner.world.contact(s.q_rad) is None
    ]
    times = planner.direct_time_s(profile.home_rad, np.stack(sols))
    assert np.allclose(goal, sols[int(np.argmin(times))])


def test_invalid_start_and_goal_are_explained(planner, profile):
    with pytest.raises(
        InvalidConfigurationError,
        match=r"start \[0.00, 0.00, 0.00, 180.00, 0.00\] deg is in collision: "
        r".* the robot's",
    ):
        planner.plan(np.radians([0, 0, 0, 180, 0]), FruitTarget("tomato-1"))
    with pytest.raises(InvalidConfigurationError, match=r"goal joint 2 = 40.000 deg is outside \[-125.0, 30.0\] deg"):
        planner.plan(profile.home_rad, JointTarget(np.radians([0, 40, 0, 0, 0])))
    with pytest.raises(
        InputError, match=r"fruit 'kiwi' is not in scene 'greenhouse' \(fruits: tomato-1, tomato-2, tomato-3\)"
    ):
        planner.plan(profile.home_rad, FruitTarget("kiwi"))


def test_goal_inside_a_plant_names_the_plant(planner, profile):
    with pytest.raises(
        InvalidConfigurationError,
        match=r"goal for --to-xyz at \[0.750, -0.250, 0.000\] m is in collision "
        r"in every arm configuration: .*plant-a",
    ):
        planner.plan(profile.home_rad, CartesianTarget((0.75, -0.25, 0.0), label="--to-xyz"))


def test_no_path_within_the_budget(profile, scene):
    tight = PickPlanner(profile, scene, settings=AcaSettings(max_landmarks=2))
    with pytest.raises(NoPathError, match=r"no collision-free path within the budget: .* 2 landmarks"):
        tight.plan(profile.home_rad, FruitTarget("tomato-1"))


def _failures(planner, profile, seeds=10) -> list[str]:
    out = []
    for fruit in planner.scene.fruits:
        for seed in range(seeds):
            try:
                planner.plan(profile.home_rad, FruitTarget(fruit.name), seed)
            except NoPathError as exc:
                out.append(str(exc))
    return out


@pytest.mark.realtime
def test_the_budget_counts_the_planners_own_cpu_time(profile):
    """Four CPU hogs take most of both cores: a budget of CPU time is spent by the planner alone,
    however long the wall clock runs meanwhile (an aisle scene: every direct line blocked)."""
    scene = aisle_scene(2)
    planner = PickPlanner(profile, scene, settings=AcaSettings(time_budget_s=0.02, max_landmarks=10**6), reuse=False)
    failures = []
    with cpu_hogs(4, seconds=120):
        for fruit in scene.fruits:
            for seed in range(10):
                try:
                    planner.plan(profile.home_rad, FruitTarget(fruit.name), seed)
                except NoPathError as exc:
                    failures.append(str(exc))
    assert failures  # 20 ms of CPU is too little for some seeds of these queries
    walls = []
    for msg in failures:
        m = re.search(r"budget: ([\d.]+) s CPU of 0\.020 s \(([\d.]+) s wall clock\)", msg)
        assert m, msg
        assert 0.02 <= float(m.group(1)) < 0.1, msg
        walls.append(float(m.group(2)))
    # the hogs took the cores for a good part of it: wall clock beyond the CPU time
    assert sum(walls) > 1.2 * 0.02 * len(failures)


def test_a_wall_clock_limit_bounds_the_plan_as_well(profile):
    # an aisle scene (every direct line blocked): some of its plans need more than 20 ms of CPU
    planner = PickPlanner(
        profile, aisle_scene(2), settings=AcaSettings(time_budget_s=10.0, wall_limit_s=0.02), reuse=False
    )
    with cpu_hogs(4, seconds=120):
        failures = _failures(planner, profile)
    assert failures
    for msg in failures:
        m = re.search(r"within the wall-clock limit: ([\d.]+) s of 0\.020 s \(([\d.]+) s CPU\)", msg)
        assert m, msg
        wall, cpu = float(m.group(1)), float(m.group(2))
        assert 0.02 <= wall < 0.5 and cpu <= wall, msg


def test_waypoints_on_a_free_line_are_removed(planner, profile):
    a = profile.home_rad
    b = a + np.radians([-20, -10, 0, 0, 0])
    path = np.stack([a, a + 0.25 * (b - a), a + 0.25 * (b - a), a + 0.7 * (b - a), b])
    out = remove_waypoints(path, planner.validator)
    assert np.array_equal(out, np.stack([a, b]))


def test_gripper_roll_is_moved_where_it_costs_least(planner, profile):
    # The roll (joint 5) moves no capsule: the planner may put its change on any segment.
    assert planner.space.free_joints.tolist() == [False, False, False, False, True]
    plan = planner.plan(profile.home_rad, FruitTarget("tomato-1", roll_rad=math.radians(90)), seed=0)
    traj = plan.trajectory
    assert np.degrees(traj.waypoints_rad[-1, 4]) == pytest.approx(90)
    _assert_dense_free(planner, traj.waypoints_rad)
    naive = traj.waypoints_rad.copy()
    naive[1:-1, 4] = naive[0, 4]  # all of the roll on the last segment
    naive_time = planner._time(naive).motion_time_s
    assert traj.motion_time_s <= naive_time + 1e-12


def test_time_optimization_keeps_the_fastest_certified_answer_and_is_deterministic(profile):
    """More answers from other seeds after the first: the motion time never gets worse, each
    round's best is recorded, the answer is free under dense sampling, and the same seed gives
    the same answer (rounds stop on motion-time gains, not on the clock)."""
    scene = aisle_scene(0)
    base = PickPlanner(profile, scene, settings=AcaSettings(optimize_rounds=0), reuse=False)
    planner = PickPlanner(profile, scene, reuse=False)
    gained = 0
    for fruit in scene.fruits:
        for seed in (0, 1):
            first = base.plan(profile.home_rad, FruitTarget(fruit.name), seed=seed)
            plan = planner.plan(profile.home_rad, FruitTarget(fruit.name), seed=seed)
            o = plan.optimization
            assert first.optimization.rounds == 0
            assert o.first_motion_time_s == pytest.approx(first.trajectory.motion_time_s, abs=1e-12)
            assert list(o.best_motion_time_s) == sorted(o.best_motion_time_s, reverse=True)
            assert len(o.best_motion_time_s) == o.rounds + 1
            assert plan.trajectory.motion_time_s == pytest.approx(o.best_motion_time_s[-1], abs=1e-12)
            assert plan.trajectory.motion_time_s <= first.trajectory.motion_time_s + 1e-12
            assert o.first_solution_s <= plan.planning_time_s + plan.timing_time_s
            _assert_dense_free(planner, plan.waypoints_rad)
            again = planner.plan(profile.home_rad, FruitTarget(fruit.name), seed=seed)
            assert np.array_equal(again.waypoints_rad, plan.waypoints_rad)
            gained += plan.trajectory.motion_time_s < first.trajectory.motion_time_s - 0.01
    assert gained >= 1  # it pays on an aisle scene


def test_a_plan_compiles_nothing_once_the_planner_is_built(profile, scene):
    """Every compiled kernel runs with one type of argument (float64, C order, writable), so the
    planner's warm-up compiles (or loads) all there is before a plan's budget starts: a fresh
    install's first plan spent 2.8 s CPU of its 2 s budget compiling the certificate again for a
    writable start, after the warm-up had used the profile's read-only home pose."""
    from daemon.core import kernel, topp

    planner = PickPlanner(profile, scene)
    compiled = (kernel._certify, kernel._distances, kernel._segments, topp._solve())
    home = profile.home_rad
    assert not home.flags.writeable  # the case that compiled twice
    planner.plan(home, FruitTarget("tomato-1"), seed=0)
    planner.plan(home.copy(), FruitTarget("tomato-2"), seed=0)
    assert [len(f.signatures) for f in compiled] == [1, 1, 1, 1]


def _box_beside_the_gripper(profile, q_rad, gap_m: float) -> Box:
    """A 4 cm cube under the outer half of the gripper's capsule (horizontal at q), its top face
    gap_m below the capsule."""
    world = CollisionWorld(profile, Scene("empty"))
    a, b = world.segments(q_rad[None])
    k = world.capsule_names.index("gripper")
    under = 0.25 * a[0, k] + 0.75 * b[0, k]
    z = min(a[0, k][2], b[0, k][2]) - profile.capsules[k].radius_m - gap_m - 0.02
    return Box("leaf", (float(under[0]), float(under[1]), float(z)), (0.04, 0.04, 0.04))


def test_a_start_inside_the_margin_escapes_on_a_line_certified_to_its_own_clearance(profile, scene):
    """A start 4 mm from an obstacle (inside the 10 mm margin, in contact with nothing) plans out:
    the path's first line ends where the full margin holds, and keeps, densely sampled with fcl,
    at least half the start's clearance; the rest of the path the full margin; the note says so.
    A start in contact stays refused."""
    start = profile.home_rad
    leaf = _box_beside_the_gripper(profile, start, 0.004)
    s = Scene("leaf", scene.prisms, (*scene.boxes, leaf), scene.fruits)
    planner = PickPlanner(profile, s)
    d0 = planner.world.distances(start).min()
    assert 0.0035 < d0 < 0.0045
    plan = planner.plan(start, FruitTarget("tomato-1"), seed=0)
    wp = plan.trajectory.waypoints_rad
    assert np.allclose(wp[0], start) and any(n.startswith("escape: the start is inside the margin") for n in plan.notes)
    assert planner.world.distances(wp[1]).min() >= planner.world.margin_m
    escape_d, _ = dense_min_distance(planner.world, wp[:2], step_deg=0.05)
    rest_d, where = dense_min_distance(planner.world, wp[1:], step_deg=0.25)
    assert escape_d >= 0.5 * d0 - 1e-6 and rest_d >= planner.world.margin_m - 1e-9, (escape_d, rest_d, where)
    inside = Scene("leaf", scene.prisms, (*scene.boxes, _box_beside_the_gripper(profile, start, -0.002)), scene.fruits)
    with pytest.raises(
        InvalidConfigurationError, match=r"start \[.*\] deg is in collision: gripper collides with obstacle 'leaf'"
    ):
        PickPlanner(profile, inside).plan(start, FruitTarget("tomato-1"))
