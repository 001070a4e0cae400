"""An obstacle dropped onto the remaining path mid-motion, end to end (issue #31): pickd on the
simulated MK2 (its own process) and on the MK2 stream (firmware_sim over a pty: the stop is the
controller's halt along the rows it holds), shipped defaults.
`scene.set` with a box on the path ahead: the stop starts within 20 ms of the request's arrival
(the real-time process's stop against the server's arrival stamp, one clock), the arm comes to
rest on its path, and the motion is planned again around the box and runs to its goal."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from daemon.core.collision import CollisionWorld
from daemon.core.scene import points_b64
from daemon.runtime.record import iter_topic, read_records
from mk2spec.robot import default_profile
from mk2spec.robot.kinematics import Kinematics
from tests.support.processes import pickd_on, wait_status
from tests.test_scene_update import GOAL_DEG, cube_points, off_polygon_deg, scene_with_box

pytestmark = pytest.mark.hil

STOP_WITHIN_S = 0.020  # the acceptance's: from the update's arrival to the stop's start


@pytest.mark.parametrize("backend", ["sim", "mk2-stream"])
def test_an_obstacle_dropped_on_the_path_ahead_stops_the_arm_on_it_and_it_goes_around(tmp_path, backend):
    profile = default_profile()
    with pickd_on(tmp_path, backend) as (d, c):
        plan = c.call("plan", to_deg=GOAL_DEG, motion="stops")
        path_deg = np.array(plan["trajectory"]["positions_deg"])
        ahead = np.radians(path_deg[int(0.8 * (len(path_deg) - 1))])
        scene, data = scene_with_box(Kinematics(profile).origins(ahead[None])[0, -2])
        world = CollisionWorld(profile, scene)
        assert world.contact(np.radians(path_deg[-1])) is None  # the goal is still reachable
        c.call("execute", plan_id=plan["plan_id"])
        wait_status(c, lambda s: s["state"] == "MOVING")
        time.sleep(0.15 * plan["motion_time_s"])
        reply = c.call("scene.set", scene=data)
        assert reply["path"] == "blocked" and reply["replan"] == "under way", reply
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        assert st["last_result"]["outcome"] == "stopped", st["last_result"]
        record = st["last_result"]["record"]
        events = d.log_events()
        blocked = next(e for e in events if e.get("event") == "path_blocked")
        stop = next(e for e in events if e.get("event") == "stop" and e.get("plan_id") == plan["plan_id"])
        took_s = (stop["at_ns"] - blocked["received_ns"]) * 1e-9
        assert 0 < took_s <= STOP_WITHIN_S, (took_s, blocked, stop)
        # at rest on its path, then planned again around the box and run to the goal
        st = wait_status(
            c, lambda s: s["state"] == "IDLE" and (s.get("last_result") or {}).get("plan_id") != plan["plan_id"]
        )
        again = st["last_result"]
        assert again["outcome"] == "done" and again["label"].endswith("(replanned)"), again
        assert np.max(np.abs(np.array(st["position_deg"]) - path_deg[-1])) < 0.05, st["position_deg"]
        # the stopped run's record: its last state at rest on the planned path
        records, complete = read_records(record)
        last = list(iter_topic(records, "/joint_states"))[-1]
        off_deg = off_polygon_deg(plan["waypoints_deg"], last["position_deg"])
        assert complete and off_deg < 0.1 and np.max(np.abs(last["velocity_deg_s"])) < 1.0, (off_deg, last)
        replan = next(e for e in d.log_events() if e.get("event") == "replanned")
        assert replan["plan_id"] == plan["plan_id"] and replan["new_plan_id"] == again["plan_id"]


def test_a_cloud_sent_as_base64_onto_the_path_ahead_stops_the_arm_within_20_ms(tmp_path):
    """`scene.update` over pickd's socket (the sim backend): a cloud of a 5 cm cube where the
    motion will be, as base64 float32 (a vision pipeline's frame); the stop starts within 20 ms of
    the request's arrival, and the motion is planned again around it and reaches its goal; the
    record's events name the cloud."""
    profile = default_profile()
    with pickd_on(tmp_path, "sim") as (d, c):
        plan = c.call("plan", to_deg=GOAL_DEG, motion="stops")
        path_deg = np.array(plan["trajectory"]["positions_deg"])
        ahead = np.radians(path_deg[int(0.8 * (len(path_deg) - 1))])
        leaf = cube_points(Kinematics(profile).origins(ahead[None])[0, -2])
        c.call("execute", plan_id=plan["plan_id"])
        wait_status(c, lambda s: s["state"] == "MOVING")
        time.sleep(0.15 * plan["motion_time_s"])
        reply = c.call("scene.update", set={"cloud": [{"name": "leaf", "points_b64": points_b64(leaf)}]})
        assert reply["path"] == "blocked" and "cloud leaf" in reply["blocked"] and reply["added"] == ["leaf"], reply
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        assert st["last_result"]["outcome"] == "stopped", st["last_result"]
        events = d.log_events()
        blocked = next(e for e in events if e.get("event") == "path_blocked")
        stop = next(e for e in events if e.get("event") == "stop" and e.get("plan_id") == plan["plan_id"])
        took_s = (stop["at_ns"] - blocked["received_ns"]) * 1e-9
        assert 0 < took_s <= STOP_WITHIN_S and "cloud leaf" in blocked["where"], (took_s, blocked)
        # the stopped run's record: the scene again at the change, the cloud as Foxglove's point cloud
        records, _ = read_records(st["last_result"]["record"])
        voxels = next(e for e in iter_topic(records, "/events") if e["event"] == "scene")["clouds"]["leaf"]["voxels"]
        clouds = [PointCloud.FromString(r.data) for r in records if r.topic == "/cloud"]
        assert sum(r.topic == "/scene" for r in records) == 2 and len(clouds) == 1, [r.topic for r in records[:5]]
        xyz = np.frombuffer(clouds[0].data, dtype="<f4").reshape(-1, 3)
        assert clouds[0].point_stride == 12 and len(xyz) == voxels and clouds[0].frame_id == "base_link"
        assert np.max(np.abs(xyz.mean(axis=0) - leaf.mean(axis=0))) < 0.01  # where the cube is
        st = wait_status(
            c, lambda s: s["state"] == "IDLE" and (s.get("last_result") or {}).get("plan_id") != plan["plan_id"]
        )
        assert st["last_result"]["outcome"] == "done" and st["scene"]["version"] == 2, st
        assert np.max(np.abs(np.array(st["position_deg"]) - path_deg[-1])) < 0.05, st["position_deg"]
        # pickctl: a cloud file put in place of the leaf (its next frame), removed, a bad name refused
        np.save(tmp_path / "leaf.npy", leaf + [0.3, 0.0, 0.0])
        r = d.pickctl("scene", "update", "--cloud", str(tmp_path / "leaf.npy"), "--cloud-resolution", "0.015")
        assert r.returncode == 0 and r.stdout.strip() == "scene greenhouse v3; replaced leaf", (r.stdout, r.stderr)
        r = d.pickctl("scene", "update", "--remove", "kiwi")
        assert r.returncode == 2 and "scene.update.remove: no item named 'kiwi'" in r.stderr, r.stderr
        r = d.pickctl("scene", "update", "--remove", "leaf", "--json")
        assert r.returncode == 0 and json.loads(r.stdout)["removed"] == ["leaf"], r.stdout
        with d.client() as c2:
            assert c2.call("status")["scene"]["version"] == 4
