"""The supervisor's parts on their own: the plans it keeps, whether one may start, and the
requests the tick answers by id."""

import threading

import numpy as np
import pytest

from daemon.core.pick import PickPlan
from daemon.core.timing import time_path
from daemon.rt.table import build_table
from daemon.runtime.plans import PlanStore, check_start
from daemon.runtime.requests import GripEndings, TickRequests
from daemon.runtime.state import RequestError
from mk2spec.robot import default_profile

PROFILE = default_profile()


def _plan(start_deg, goal_deg) -> PickPlan:
    path = np.radians([start_deg, goal_deg])
    traj = time_path(path, PROFILE.velocity_max_rad_s, PROFILE.acceleration_max_rad_s2, 0.2)
    return PickPlan(path[0], path[-1], traj, 0.0, 0.0, 0, 0, 0)


def test_the_store_forgets_the_oldest_beyond_its_limit_and_names_the_ids_it_has():
    store, plan = PlanStore(), _plan([0, 0, 0, 0, 0], [10, 0, 0, 0, 0])
    table = build_table(plan.trajectory, 0.004)
    ids = [store.add(plan, ("s", 1), "", table).plan_id for _ in range(PlanStore.LIMIT + 2)]
    assert ids[:3] == ["p1", "p2", "p3"] and store.newest(PlanStore.LIMIT) == ids[2:]
    assert store.get("p52").label == "p52" and store.newest(2) == ["p51", "p52"]
    with pytest.raises(RequestError, match=r"plan 'p1' does not exist \(known: p3, p4, .*p52\)") as e:
        store.get("p1")
    assert e.value.code == "unknown_plan"


def test_a_plan_starts_only_in_its_scene_and_where_the_arm_is():
    store, plan = PlanStore(), _plan([0, 0, 0, 0, 0], [10, 0, 0, 0, 0])
    stored = store.add(plan, ("greenhouse", 2), "", build_table(plan.trajectory, 0.004))
    here = np.radians([0.05, 0, 0, 0, 0])
    check_start(stored, ("greenhouse", 2), here, 0.1)  # within the tolerance
    with pytest.raises(
        RequestError, match=r"plan p1 was made for scene 'greenhouse' version 2; the current .* version 3"
    ):
        check_start(stored, ("greenhouse", 3), here, 0.1)
    with pytest.raises(
        RequestError,
        match=r"p1 starts at \[0.0, 0.0, .*\] deg but the arm is at \[0.5, 0.0, .*\] deg \(tolerance 0.1 deg\)",
    ):
        check_start(stored, ("greenhouse", 2), np.radians([0.5, 0, 0, 0, 0]), 0.1)
    with pytest.raises(RequestError, match="the arm is at unknown deg"):
        check_start(stored, ("greenhouse", 2), None, 0.1)


def test_each_answer_wakes_the_request_of_its_id_and_a_silent_loop_is_a_timeout_naming_what():
    sent = []
    requests = TickRequests(sent.append)

    def answer_later():
        while len(sent) < 1:
            threading.Event().wait(0.001)
        requests.answer(999, {"ok": "not for anyone"})  # a late answer to a request no longer waiting
        requests.answer(sent[0], {"accepted": True})

    t = threading.Thread(target=answer_later)
    t.start()
    assert requests.ask(lambda rid: rid, 5.0, "accept the motion") == {"accepted": True}
    t.join()
    with pytest.raises(RequestError, match=r"the real-time loop did not handle the reset within 0.0 s") as e:
        requests.ask(lambda rid: rid, 0.01, "handle the reset")
    assert e.value.code == "timeout" and sent == [1, 2]


def test_a_grip_end_is_taken_once_by_its_waiter():
    endings = GripEndings()
    threading.Timer(0.05, endings.end, (7, {"outcome": "holding", "duration_s": 0.18})).start()
    assert endings.wait(7, "close", 5.0) == {"outcome": "holding", "duration_s": 0.18}
    with pytest.raises(RequestError, match=r"the gripper's close did not end within 0.0 s"):
        endings.wait(7, "close", 0.02)
