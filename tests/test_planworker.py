"""The planning worker process: a worker that dies is replaced, and pickd keeps planning."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from daemon.core.pick import FruitTarget
from daemon.core.scene import default_scene
from daemon.runtime.planworker import PlanningWorker
from daemon.runtime.state import RequestError
from mk2spec.robot import default_profile


def test_a_killed_worker_fails_its_request_clearly_and_the_next_one_plans():
    worker = PlanningWorker(None, 0.01, 2.0)
    try:
        worker.warm_up()
        (pid,) = worker.worker_pids()
        scene = default_scene()
        key, scene_dict = (scene.name, 1), scene.to_dict()
        home = default_profile().home_rad
        os.kill(pid, signal.SIGKILL)
        outcomes = []
        for _ in range(3):
            try:
                plan = worker.submit(key, scene_dict, home, FruitTarget("tomato-2"), 0).result(timeout=60)
                outcomes.append(plan)
                break
            except RequestError as exc:
                assert exc.code == "planner_failed" and "ask again" in str(exc)
                outcomes.append(exc)
        assert not isinstance(outcomes[-1], Exception) and np.isfinite(outcomes[-1].trajectory.motion_time_s)
        assert worker.restarts == 1 and worker.worker_pids() and worker.worker_pids()[0] != pid
    finally:
        worker.shutdown()


def test_a_bad_request_is_its_own_error_not_a_dead_worker():
    worker = PlanningWorker(None, 0.01, 2.0)
    try:
        scene = default_scene()
        with pytest.raises(Exception) as info:
            worker.submit((scene.name, 1), scene.to_dict(), default_profile().home_rad, FruitTarget("x"), 0).result(
                timeout=60
            )
        assert not isinstance(info.value, RequestError) or info.value.code != "planner_failed"
        assert worker.restarts == 0
    finally:
        worker.shutdown()


def test_replaced_workers_leave_no_thread_behind():
    """Each replacement starts its worker from a thread that must live as long as that worker
    (PR_SET_PDEATHSIG); once the worker is replaced the thread ends. One thread per killed worker
    was the campaign's memory growth (~300 kB per worker_kill)."""
    worker = PlanningWorker(None, 0.01, 2.0)
    try:
        worker.warm_up()

        def parents() -> int:
            return sum(t.name == "planner-worker-parent" and t.is_alive() for t in threading.enumerate())

        for k in range(2):  # a thread left per replacement shows as two after the second
            (pid,) = worker.worker_pids()
            os.kill(pid, signal.SIGKILL)
            for _ in range(3):
                try:
                    worker.warm_up()
                    break
                except RequestError as exc:
                    assert exc.code == "planner_failed"
            deadline = time.monotonic() + 5
            while parents() > 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert worker.restarts == k + 1 and parents() == 1, (worker.restarts, parents())
    finally:
        worker.shutdown()
    deadline = time.monotonic() + 5
    while any(t.name == "planner-worker-parent" and t.is_alive() for t in threading.enumerate()):
        assert time.monotonic() < deadline, "a worker's parent thread outlived the shutdown"
        time.sleep(0.05)
