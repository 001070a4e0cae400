"""A new scene while the arm moves (issue #31, daemon/runtime/scene_update.py): an obstacle on the
path ahead stops the arm on its path and the motion is planned again around it; one off the path
lets the motion go on; a scene during a pick cycle is refused. On the in-process rig (simulated
clock); the same end to end over pickd's socket: tests/test_hil_scene_update.py."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.line_validator import MotionValidator
from daemon.core.monitor import current_line, curves_ahead, first_blocked
from daemon.core.pick import FruitTarget, JointTarget
from daemon.core.scene import default_scene, parse_scene, points_b64
from daemon.runtime.supervisor import RequestError, State
from mk2spec.errors import InputError
from mk2spec.robot.kinematics import Kinematics
from tests.conftest import dense_min_distance
from tests.support.rig import SimRig

GOAL_DEG = [100.0, -60.0, 60.0, 90.0, 0.0]


@pytest.fixture
def rig(tmp_path):
    r = SimRig(tmp_path / "records", speedup=4.0)  # paced: the test thread acts mid-motion
    yield r
    r.close()


def scene_with_box(centre_m, size_m: float = 0.05) -> tuple[object, dict]:
    data = default_scene().to_dict()
    data["box"] = [*data.get("box", []), {"name": "leaf", "center": list(map(float, centre_m)), "size": [size_m] * 3}]
    return parse_scene(data, "scene"), data


def off_polygon_deg(waypoints_deg, q_deg) -> float:
    """The joint-space distance (deg) from q to the nearest point of the polygon's lines."""
    wp, q = np.asarray(waypoints_deg, dtype=float), np.asarray(q_deg, dtype=float)
    best = np.inf
    for a, b in zip(wp[:-1], wp[1:], strict=True):
        d = b - a
        lam = np.clip(np.dot(q - a, d) / max(np.dot(d, d), 1e-300), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(q - (a + lam * d))))
    return best


def box_ahead(profile, trajectory, at_fraction: float):
    """A 5 cm box around the wrist where the motion puts it at `at_fraction` of its time."""
    q, _, _ = trajectory.sample(np.array([at_fraction * trajectory.motion_time_s]))
    return Kinematics(profile).origins(q)[0, -2]


def test_the_curves_ahead_start_at_the_line_the_arm_is_on(planner, profile):
    """A motion through via points around the plants: mid-way along its second line the curves
    ahead are lines 2 on and, on the smooth path, the blends at via points 1 on (the arm may be
    in the first); the planner's own world certifies all of them again."""
    world = CollisionWorld(profile, default_scene())
    for motion in ("stops", "smooth"):
        traj = planner.plan(profile.home_rad, FruitTarget("tomato-1"), seed=0, motion=motion).trajectory
        lines = len(traj.waypoints_rad) - 1
        assert lines >= 2, traj.waypoints_rad
        assert current_line(traj, -1.0) == 0 and current_line(traj, 1e9) == lines - 1
        if motion == "stops":
            t_mid = traj.start_times_s[1] + 0.5 * traj.segments[1].duration_s
        else:  # the time its path parameter is half-way along line 2
            ends = np.cumsum(np.linalg.norm(np.diff(traj.waypoints_rad, axis=0), axis=1))
            t = np.linspace(0.0, traj.motion_time_s, 2000)
            s = traj.segments[0].timing.at(t)[0]
            t_mid = float(t[np.searchsorted(s, 0.5 * (ends[0] + ends[1]))])
        assert current_line(traj, t_mid) == 1
        names = [c for c, _ in curves_ahead(traj, 1)]
        assert names[: lines - 1] == [f"line {k + 1}" for k in range(1, lines)]
        blends = names[lines - 1 :]
        assert (motion == "stops") == (not blends) and all(int(b.rsplit(" ", 1)[1]) >= 1 for b in blends)
        assert first_blocked(MotionValidator(world), curves_ahead(traj)) is None


def test_an_obstacle_on_the_path_ahead_stops_the_arm_on_it_and_the_motion_is_planned_around(rig, profile):
    sup = rig.sup
    stored = sup.plan(JointTarget(np.radians(GOAL_DEG)), motion="stops")
    traj = stored.plan.trajectory
    scene, data = scene_with_box(box_ahead(profile, traj, 0.8))
    world = CollisionWorld(profile, scene)
    assert world.contact(traj.waypoints_rad[-1]) is None and world.contact(traj.waypoints_rad[0]) is None
    sup.execute(stored.plan_id)
    rig.wait(lambda: sup.state == State.MOVING)
    rig.wait_sim(0.15 * traj.motion_time_s)
    reply = sup.set_scene(scene, data)
    assert reply["path"] == "blocked" and reply["replan"] == "under way" and "leaf" in reply["blocked"], reply
    assert reply["checked_after_s"] < 0.5  # on a simulated clock: pickd's 20 ms is the HIL test's
    stopped = rig.wait_result()
    assert stopped.plan_id == stored.plan_id and stopped.outcome == "stopped", stopped
    # at rest on its path: the held configuration is on the planned polygon
    assert off_polygon_deg(np.degrees(traj.waypoints_rad), np.degrees(sup.hold_rad)) < 0.05
    again = rig.wait_result(after=stopped)
    assert again.outcome == "done" and again.label.endswith("(replanned)"), again
    assert np.degrees(np.max(np.abs(sup.hold_rad - traj.waypoints_rad[-1]))) < 0.05
    replanned = sup.plans.get(again.plan_id).plan.trajectory
    d, where = dense_min_distance(world, replanned.waypoints_rad, step_deg=0.25)
    assert d >= world.margin_m - 1e-9, where


def test_an_obstacle_off_the_path_lets_the_motion_go_on(rig, profile):
    sup = rig.sup
    stored = sup.plan(JointTarget(np.radians(GOAL_DEG)), motion="stops")
    scene, data = scene_with_box([-0.4, -0.5, 0.3])
    sup.execute(stored.plan_id)
    rig.wait(lambda: sup.state == State.MOVING)
    reply = sup.set_scene(scene, data)
    assert reply["path"] == "clear" and "blocked" not in reply, reply
    result = rig.wait_result()
    assert result.plan_id == stored.plan_id and result.outcome == "done"
    assert sup.scene_key[1] == 2


def test_a_scene_during_a_pick_cycle_is_refused(rig):
    rig.sup.pick()
    with pytest.raises(RequestError, match=r"scene.set refused: pick cycle 1 is running; stop it first"):
        rig.sup.set_scene(default_scene(), default_scene().to_dict())
    rig.sup.stop()
    rig.wait(lambda: rig.sup.cycle.finished and rig.sup.state == State.IDLE)


def cube_points(centre_m, size_m: float = 0.05, spacing_m: float = 0.005) -> np.ndarray:
    """A cube's volume as points (a cloud of it)."""
    g = np.arange(-0.5 * size_m, 0.5 * size_m + 1e-9, spacing_m)
    return np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3) + np.asarray(centre_m, dtype=float)


def test_scene_update_puts_and_removes_items_by_name_and_a_clouds_next_frame_updates_its_field(rig):
    """A cloud added as base64 float32; the same name again is its next frame (the field updated
    on its grid, not built: `exact` False); another item put leaves the cloud's field as it was
    and the picked fruits picked; removal by name; bad updates named and nothing changed."""
    sup = rig.sup
    pts = cube_points([-0.4, -0.5, 0.3])
    cloud = {"name": "leaf", "points_b64": points_b64(pts), "resolution_m": 0.01}
    reply = sup.update_scene({"cloud": [cloud]}, None)
    assert reply["added"] == ["leaf"] and reply["version"] == 2 and reply["replaced"] == [], reply
    first = sup.scene.clouds[0]
    assert first.name == "leaf" and first.exact and first.occupied_count == 6**3
    reply = sup.update_scene({"cloud": [{**cloud, "points_b64": points_b64(pts + [0.01, 0.0, 0.0])}]}, None)
    moved = sup.scene.clouds[0]
    assert reply["replaced"] == ["leaf"] and not moved.exact and moved.shape == first.shape
    assert np.array_equal(np.argwhere(moved.occupied), np.argwhere(first.occupied) + [1, 0, 0])
    sup.picked_fruits.add("tomato-1")
    stake = {"name": "stake", "center": [-0.4, 0.5, 0.3], "size": [0.02, 0.02, 0.5]}
    reply = sup.update_scene({"box": [stake]}, None)
    assert reply["added"] == ["stake"] and sup.scene.clouds[0] is moved and "tomato-1" in sup.picked_fruits
    reply = sup.update_scene(None, ["leaf", "stake"])
    assert reply["removed"] == ["leaf", "stake"] and sup.scene.clouds == () and "stake" not in sup.scene.obstacle_names
    version = sup.scene_version
    bad = [
        ((None, ["kiwi"]), r"scene\.update\.remove: no item named 'kiwi' in scene 'greenhouse' \(items: "),
        (
            ({"cloud": [{**cloud, "points_b64": "QUJDREVGR0hJSktMTU5PUA=="}]}, None),
            r"points_b64: 16 bytes is not a whole",
        ),
        (({"cloud": [{**cloud, "points_b64": "@@@"}]}, None), r"cloud\[0\] \(leaf\)\.points_b64: not base64"),
        (({"plant": []}, None), r"scene\.update\.set: expected lists of items under obstacle, .*got \['plant'\]"),
        (({"box": [{"center": [0, 0, 0]}]}, None), r"scene\.update\.set\.box\[0\]: expected an item with a 'name'"),
    ]
    for (put, remove), message in bad:
        with pytest.raises(InputError, match=message):
            sup.update_scene(put, remove)
    assert sup.scene_version == version


def test_a_cloud_put_on_the_path_ahead_stops_the_arm_and_the_motion_is_planned_around(rig, profile):
    """scene.update's cloud is checked against the path ahead as scene.set's box is."""
    sup = rig.sup
    stored = sup.plan(JointTarget(np.radians(GOAL_DEG)), motion="stops")
    traj = stored.plan.trajectory
    leaf = {"name": "leaf", "points_b64": points_b64(cube_points(box_ahead(profile, traj, 0.8))), "resolution_m": 0.01}
    sup.execute(stored.plan_id)
    rig.wait(lambda: sup.state == State.MOVING)
    rig.wait_sim(0.15 * traj.motion_time_s)
    reply = sup.update_scene({"cloud": [leaf]}, None)
    assert reply["path"] == "blocked" and "cloud leaf" in reply["blocked"] and reply["added"] == ["leaf"], reply
    stopped = rig.wait_result()
    assert (
        stopped.outcome == "stopped"
        and off_polygon_deg(np.degrees(traj.waypoints_rad), np.degrees(sup.hold_rad)) < 0.05
    )
    again = rig.wait_result(after=stopped)
    assert again.outcome == "done" and again.label.endswith("(replanned)"), again
    world = CollisionWorld(profile, sup.scene)
    d, where = dense_min_distance(world, sup.plans.get(again.plan_id).plan.trajectory.waypoints_rad, step_deg=0.25)
    assert d >= world.margin_m - 1e-9, where
