"""The pick cycle's planning: worlds with fruits, the attached fruit, the Cartesian approach,
skipped fruits and the pick order."""

import itertools
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.cycle import CycleError, CyclePlanner, CycleSettings
from daemon.core.ordering import best_order, exact_order, heuristic_order, order_time_s
from daemon.core.scene import Box, Drop, Fruit, Scene
from daemon.core.wire import cycle_to_dict
from mk2spec.robot.kinematics import PickerIk
from tests.conftest import dense_min_distance


@pytest.fixture(scope="module")
def cycle_planner(profile, scene):
    return CyclePlanner(profile, scene)


@pytest.fixture(scope="module")
def default_cycle(cycle_planner, profile):
    return cycle_planner.plan_cycle(profile.home_rad)


def _segment_distance(p, a, b):
    ab = b - a
    u = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + u[:, None] * ab), axis=1)


@pytest.fixture(scope="module")
def stopping_cycle(profile, scene):
    """The cycle of motions that each stop at their end (the paper's way, `flow = false`)."""
    return CyclePlanner(profile, scene, cycle=CycleSettings(flow=False)).plan_cycle(profile.home_rad)


FLOWING = ["transfer+approach", "close", "detach+retreat+to-drop", "open"]
STOPPING = ["transfer", "approach", "close", "detach", "retreat", "to-drop", "open"]


def _attached(kind: str) -> bool:
    """Whether the fruit is in the gripper during a step of this kind."""
    return any(part in ("detach", "retreat", "to-drop") for part in kind.split("+"))


@pytest.mark.parametrize("flow", [True, False])
def test_the_default_scene_is_picked_whole(default_cycle, stopping_cycle, scene, flow):
    cycle = default_cycle if flow else stopping_cycle
    assert sorted(cycle.sequence) == sorted(f.name for f in scene.fruits)
    assert cycle.skipped == ()
    for fc in cycle.fruits:
        assert [s.kind for s in fc.steps] == (FLOWING if flow else STOPPING)
        # consecutive motions join up: each starts where the one before ended
        plans = [s.plan for s in fc.steps if s.plan is not None]
        for a, b in itertools.pairwise(plans):
            np.testing.assert_allclose(a.goal_rad, b.start_rad, atol=1e-12)
        assert fc.time_s >= fc.lower_bound_s > 0
    for a, b in itertools.pairwise(cycle.fruits):
        np.testing.assert_allclose(a.end_rad, b.start_rad, atol=1e-12)
    total = sum(s.duration_s for fc in cycle.fruits for s in fc.steps)
    assert cycle.cycle_time_s == pytest.approx(total)
    # the computed cycle is no shorter than its lower-bound estimate
    assert cycle.cycle_time_s >= cycle.estimate_s


def test_the_flowing_cycle_stops_only_where_the_gripper_acts(default_cycle, stopping_cycle):
    """Fewer motions, each blended through its corners (at rest only at its end), a shorter
    cycle than the stopping one of the same fruits in the same order, and the same lower bound."""
    assert default_cycle.sequence == stopping_cycle.sequence
    for fc in default_cycle.fruits:
        for m in fc.motions:
            assert m.plan.motion == "smooth" and m.plan.trajectory.stops == (), (fc.fruit, m.kind, m.plan.notes)
            t = np.linspace(0.0, m.plan.trajectory.motion_time_s, 400)[1:-1]
            _, qd, _ = m.plan.trajectory.sample(t)
            assert np.min(np.max(np.abs(qd), axis=1)) > 1e-3, (fc.fruit, m.kind)  # never at rest on the way
    assert default_cycle.cycle_time_s < 0.8 * stopping_cycle.cycle_time_s
    assert default_cycle.lower_bound_s == pytest.approx(stopping_cycle.lower_bound_s, rel=1e-9)


@pytest.mark.parametrize("flow", [True, False])
@pytest.mark.parametrize("seed", [None, 6])  # the default scene; a plant whose transfer and to-drop search
def test_a_fruit_planned_in_two_parts_is_the_fruit_planned_whole(profile, scene, seed, flow):
    """plan_fruit_start (every step up to the retreat) and finish_fruit (the to-drop) give the
    FruitCycle plan_fruit does: the same grasp, the same motions (two planners, fresh each: a
    planner's earlier answers shape its later ones)."""
    from daemon.core.scenegen import plant_scene

    world = scene if seed is None else plant_scene(seed)
    names = tuple(f.name for f in world.fruits)
    settings = CycleSettings(flow=flow)
    order, _, _ = CyclePlanner(profile, world, cycle=settings).estimate(profile.home_rad, names)
    left = tuple(n for n in names if n != order[0])
    whole = CyclePlanner(profile, world, cycle=settings).plan_fruit(profile.home_rad, order[0], left, 3)
    parts = CyclePlanner(profile, world, cycle=settings)
    begun = parts.plan_fruit_start(profile.home_rad, order[0], left, 3)
    split = parts.finish_fruit(begun, left)
    out = next(s for s in split.steps if s.kind.endswith("to-drop"))  # from the grasp when flowing
    np.testing.assert_allclose(out.plan.start_rad, begun.retreat.start_rad if flow else begun.retreat.goal_rad)
    if flow:  # the way back out of an early transfer whose to-drop does not plan: the approach reversed
        np.testing.assert_allclose(begun.back_out.start_rad, begun.transfer.goal_rad, atol=1e-12)
        np.testing.assert_allclose(
            begun.back_out.goal_rad, begun.transfer.waypoints_rad[begun.in_stretch.first], atol=1e-12
        )
    else:
        assert begun.back_out is None
    assert [s.kind for s in split.steps] == [s.kind for s in whole.steps]
    for a, b in zip(whole.steps, split.steps, strict=True):
        assert a.duration_s == pytest.approx(b.duration_s, abs=1e-12), a.kind
        if a.plan is not None:
            np.testing.assert_allclose(a.plan.waypoints_rad, b.plan.waypoints_rad, atol=1e-12)
    assert split.steps[0].plan is begun.transfer and split.max_tcp_deviation_m == whole.max_tcp_deviation_m
    np.testing.assert_allclose(split.end_rad, whole.end_rad, atol=1e-12)


def test_every_motion_is_free_in_its_world(default_cycle, cycle_planner, profile, scene):
    """Re-checked densely with fcl: the fruits left on the plant are obstacles, the picked one
    travels in the gripper from the detach to the drop."""
    left = [f.name for f in scene.fruits]
    for fc in default_cycle.fruits:
        others = tuple(n for n in left if n != fc.fruit)
        for step in fc.steps:
            if step.plan is None:
                continue
            attached = fc.fruit if _attached(step.kind) else None
            world = cycle_planner.planner(others, attached).world
            traj = step.plan.trajectory  # its samples: a smooth motion leaves the polygon at its corners
            q, _, _ = traj.sample(np.linspace(0.0, traj.motion_time_s, 300))
            d, where = dense_min_distance(world, q, step_deg=0.5)
            assert d >= world.margin_m / 2, f"{fc.fruit} {step.kind}: {where}"
        left.remove(fc.fruit)


def test_the_approach_keeps_the_tcp_on_the_cartesian_line(stopping_cycle, cycle_planner, scene):
    kin = cycle_planner.kin
    tol = CycleSettings().tcp_tolerance_m
    for fc in stopping_cycle.fruits:
        fruit = np.array(scene.fruit(fc.fruit).position_m)
        for step in fc.steps:
            if step.kind not in ("approach", "retreat"):
                continue
            traj = step.plan.trajectory
            q, _, _ = traj.sample(np.linspace(0.0, traj.motion_time_s, 2000))
            tcp, _ = kin.tcp(q)
            ends, _ = kin.tcp(traj.waypoints_rad[[0, -1]])
            dev = _segment_distance(tcp, ends[0], ends[1])
            assert dev.max() <= tol, f"{fc.fruit} {step.kind}: {dev.max() * 1000:.2f} mm"
            assert dev.max() <= fc.max_tcp_deviation_m  # the proved bound holds
            # the line runs from the standoff to the fruit (approach) and back out (retreat)
            near = min(np.linalg.norm(ends - fruit, axis=1))
            far = max(np.linalg.norm(ends - fruit, axis=1))
            assert near < 1e-6 or step.kind == "retreat"
            assert far == pytest.approx(CycleSettings().standoff_m, abs=1e-6)


@pytest.mark.parametrize("tolerance_m", [None, 0.0005])  # the default; one that splits the lines
def test_a_flowing_motion_keeps_its_straight_stretch(profile, scene, tolerance_m):
    """Every sample of the approach within straight_m of the grasp (the last of the transfer's
    flow into it), and of the retreat, lies within the tolerance of the Cartesian line, within
    the proved bound; the stretch reaches straight_m out (its blend did not eat it)."""
    settings = CycleSettings() if tolerance_m is None else CycleSettings(tcp_tolerance_m=tolerance_m)
    planner = CyclePlanner(profile, scene, cycle=settings)
    fc = planner.plan_fruit(profile.home_rad, "tomato-1", ())
    assert [s.kind for s in fc.steps] == FLOWING
    for step in fc.motions:
        st = step.stretch
        traj = step.plan.trajectory
        q, _, _ = traj.sample(np.linspace(0.0, traj.motion_time_s, 4000))
        tcp, _ = planner.kin.tcp(q)
        near = np.linalg.norm(tcp - st.grasp_m, axis=1) <= settings.straight_m
        # the stretch is the run of samples next to the grasp (the motion's end, or its start)
        run = np.flatnonzero(~near)
        part = tcp[run[-1] + 1 :] if step.kind == "transfer+approach" else tcp[: run[0]]
        dev = _segment_distance(part, st.from_m, st.to_m)
        assert len(part) > 100 and dev.max() <= settings.tcp_tolerance_m, (step.kind, dev.max())
        assert dev.max() <= fc.max_tcp_deviation_m
        assert st.last - st.first >= (1 if tolerance_m is None else 2)  # the tight one: split lines


def test_a_tight_tolerance_splits_the_approach(profile, scene):
    loose = CyclePlanner(profile, scene, cycle=CycleSettings(flow=False)).plan_fruit(profile.home_rad, "tomato-1", ())
    tight = CyclePlanner(profile, scene, cycle=CycleSettings(tcp_tolerance_m=0.0005, flow=False)).plan_fruit(
        profile.home_rad, "tomato-1", ()
    )
    assert len(tight.motions[1].plan.waypoints_rad) > len(loose.motions[1].plan.waypoints_rad)
    assert tight.max_tcp_deviation_m <= 0.0005 < loose.max_tcp_deviation_m


def test_an_impossible_tolerance_is_a_clear_error(profile, scene):
    planner = CyclePlanner(profile, scene, cycle=CycleSettings(tcp_tolerance_m=1e-9))
    with pytest.raises(CycleError, match=r"the TCP leaves the straight line by up to .* mm \(tcp_tolerance 0.0 mm\)"):
        planner.plan_fruit(profile.home_rad, "tomato-1", ())


def test_other_fruits_are_obstacles_and_the_grasped_one_is_attached(profile, scene):
    ik = PickerIk(CollisionWorld(profile, scene).kin)
    f1 = scene.fruit("tomato-1")
    plain = CollisionWorld(profile, scene)
    grasp = next(s.q_rad for s in ik.solve(f1.position_m) if plain.contact(s.q_rad) is None)
    hit = CollisionWorld(profile, scene, fruit_obstacles=(f1,)).contact(grasp)
    assert hit is not None and hit.other == "obstacle 'fruit tomato-1'"
    # a fruit far bigger than the gripper, attached: it reaches into the plant behind it
    big = Fruit("melon", f1.position_m, 0.07)
    hit = CollisionWorld(profile, scene, attached=big).contact(grasp)
    assert hit is not None and hit.link == "attached melon" and hit.other == "obstacle 'plant-a'"


def _board_scene(radius_m: float) -> Scene:
    """A fruit in the open with a board beside its approach line, 50 mm from the axis: the
    gripper (35 mm) passes it with its margin, a fruit of 45 mm radius dragged out does not."""
    p = np.array([0.5, -0.1, 0.25])
    u = np.array([p[0], p[1], 0.0]) / math.hypot(p[0], p[1])
    side = np.array([u[1], -u[0], 0.0])
    centre = p - 0.075 * u + (0.05 + 0.005) * side  # from 5 to 10 cm behind the fruit, 1 cm thick
    yaw = math.degrees(math.atan2(u[1], u[0]))
    return Scene(
        "board",
        boxes=(Box("board", tuple(centre), (0.05, 0.01, 0.1), yaw), Box("floor", (0.5, 0.0, -0.95), (3, 3, 0.1))),
        fruits=(Fruit("f", tuple(p), radius_m),),
        drop=Drop((0.0, -0.4, -0.2)),
    )


def test_a_retreat_that_would_drag_the_fruit_through_an_obstacle_is_refused(profile):
    small = CyclePlanner(profile, _board_scene(0.03)).plan_cycle(profile.home_rad)
    assert small.sequence == ("f",)
    big = CyclePlanner(profile, _board_scene(0.045)).plan_cycle(profile.home_rad)
    assert big.sequence == ()
    (skip,) = big.skipped
    # (flowing, the retreat's own end is where it fails: 6.0 mm; stopping, the pull's line, 8.9 mm)
    assert skip.fruit == "f" and re.search(r"attached f is \d+\.\d mm from obstacle 'board'", skip.reason), skip


def test_unpickable_fruits_are_skipped_with_their_reason_and_the_others_picked(profile, scene):
    fruits = (*scene.fruits, Fruit("far", (1.6, 0.0, 0.2)), Fruit("inside", (0.62, -0.2, -0.15)))
    s = Scene(scene.name, scene.prisms, scene.boxes, fruits, drop=scene.drop)
    plan = CyclePlanner(profile, s).plan_cycle(profile.home_rad)
    assert sorted(plan.sequence) == ["tomato-1", "tomato-2", "tomato-3"]
    reasons = {k.fruit: k.reason for k in plan.skipped}
    assert set(reasons) == {"far", "inside"}
    assert "reach" in reasons["far"]
    assert "grasp: gripper collides with obstacle 'plant-a'" in reasons["inside"]


def test_a_scene_without_a_drop_is_refused(profile, scene):
    s = Scene(scene.name, scene.prisms, scene.boxes, scene.fruits)
    plan = CyclePlanner(profile, s).plan_cycle(profile.home_rad)
    assert plan.sequence == () and all("has no [drop]" in k.reason for k in plan.skipped)


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_exact_order_agrees_with_brute_force(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        first, after = rng.uniform(1, 5, n), rng.uniform(1, 5, (n, n))
        brute = min(order_time_s(list(p), first, after) for p in itertools.permutations(range(n)))
        order = exact_order(first, after)
        assert sorted(order) == list(range(n))
        assert order_time_s(order, first, after) == pytest.approx(brute)


def test_the_heuristic_orders_many_fruits_and_beats_nearest_neighbour():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (14, 2))
    after = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    first = np.linalg.norm(pts - [0.5, 0.5], axis=1)
    order = best_order(first, after)  # 14 > EXACT_UP_TO: the heuristic
    assert sorted(order) == list(range(14))
    assert order == heuristic_order(first, after)
    # never worse than the exact answer on a subset small enough to check
    sub = slice(0, 8)
    t_h = order_time_s(heuristic_order(first[sub], after[sub, sub]), first[sub], after[sub, sub])
    t_x = order_time_s(exact_order(first[sub], after[sub, sub]), first[sub], after[sub, sub])
    assert t_x <= t_h + 1e-12 and t_h <= 1.25 * t_x


@pytest.mark.parametrize("flow", [True, False])
def test_cycle_json_carries_every_sample(default_cycle, stopping_cycle, flow):
    cycle = default_cycle if flow else stopping_cycle
    d = cycle_to_dict(cycle, 0.004)
    assert d["sequence"] == list(cycle.sequence)
    kinds = FLOWING if flow else STOPPING
    motions = [k for k in kinds if k not in ("close", "detach", "open")]
    actions = [k for k in kinds if k in ("close", "detach", "open")]
    assert [m["kind"] for m in d["motions"][: len(motions)]] == motions
    assert [a["kind"] for a in d["actions"][: len(actions)]] == actions
    assert d["lower_bound_s"] == pytest.approx(cycle.lower_bound_s) and d["lower_bound_ratio"] > 1
    assert sum(f["lower_bound_s"] for f in d["fruits"]) == pytest.approx(d["lower_bound_s"])
    assert all(m["settle_s"] == pytest.approx(0.2) for m in d["motions"])  # every motion ends in a stop
    total = sum(m["motion_time_s"] + m["settle_s"] for m in d["motions"]) + sum(a["duration_s"] for a in d["actions"])
    assert d["cycle_time_s"] == pytest.approx(total)
    for m in d["motions"]:
        pos = m["trajectory"]["positions_deg"]
        n = math.floor(m["motion_time_s"] / 0.004 + 1e-9) + 1
        assert len(pos) in (n, n + 1)
        assert pos[0] == pytest.approx(m["waypoints_deg"][0], abs=1e-5)
        assert pos[-1] == pytest.approx(m["waypoints_deg"][-1], abs=1e-5)


def test_pickctl_plan_cycle():
    run = subprocess.run(
        [sys.executable, "-m", "daemon.cli.main", "plan", "--cycle", "--json"], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    d = json.loads(run.stdout)
    assert len(d["sequence"]) == 3 and d["seconds_per_fruit"] == pytest.approx(d["cycle_time_s"] / 3)
    human = subprocess.run([sys.executable, "-m", "daemon.cli.main", "plan", "--cycle"], capture_output=True, text=True)
    assert human.returncode == 0 and "fruits per hour" in human.stdout
    for name in d["sequence"]:
        assert f"  {name}: " in human.stdout
