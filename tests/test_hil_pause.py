"""Pause and resume on every streamed backend (issue #32): a pause mid-motion brings the arm to
rest on its path within the braking time computed, PAUSED holds it there, and resume runs the
rest of the same path to the goal, re-timed from rest; the motion's time is the pause's and the
rest's computed times. Refusals while nothing is paused or while paused are the API's."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from daemon.cli.client import DaemonError
from daemon.runtime.record import iter_topic, read_records
from tests.support.bounds import assert_setpoints_within_bounds
from tests.support.processes import pickd_on, wait_status
from tests.test_scene_update import GOAL_DEG

pytestmark = pytest.mark.hil

AT_REST_DEG_S = math.degrees(0.01)  # the tick's own judgement (motion.at_rest_rad_s)
PERIOD_S = {"sim": 0.004, "mk2-stream": 0.005, "canopen": 0.004}
# The MK2 stream's drive makes each tick's row its own a period later than the tick (its one-period
# interpolation, hal/mk2/driver.py), so its arm comes to rest a tick after the brake's computed end
# (measured here 9-14 ms after it, 11 runs; the sim 4 ms, CAN 0-4 ms).
APPLIED_LATER_TICKS = {"sim": 0, "mk2-stream": 1, "canopen": 0}


def _rest_after(states: list[dict], t_ns: int) -> int:
    """The first state after t_ns from which the arm stays at rest (every joint below the tick's
    at-rest speed): when the brake really ended, as the drive measured it."""
    later = [s for s in states if s["t_ns"] >= t_ns]
    rest = None
    for s in later:
        if max(abs(v) for v in s["velocity_deg_s"]) <= AT_REST_DEG_S:
            rest = rest or s["t_ns"]
        else:
            rest = None
    assert rest is not None, "the arm never came to rest in the record"
    return rest


@pytest.mark.parametrize(
    "backend,motion",
    [
        ("sim", "smooth"),
        ("sim", "stops"),
        ("mk2-stream", "smooth"),
        ("mk2-stream", "stops"),
        # CAN's via points dwell for the start's lead (224 ms) where the plan says 0.2 s: a motion
        # that stops measures +1.9..+2.7% over computed with or without a pause (docs/execution.md)
        pytest.param("canopen", "smooth", marks=pytest.mark.can),
    ],
)
def test_a_pause_mid_motion_rests_on_the_path_in_the_braking_time_and_resume_ends_at_the_goal(
    tmp_path, backend, motion
):
    with pickd_on(tmp_path, backend) as (d, c):
        with pytest.raises(DaemonError, match=r"pause refused: nothing moves \(the supervisor is IDLE\)"):
            c.call("pause")
        with pytest.raises(DaemonError, match=r"resume refused: nothing is paused"):
            c.call("resume")
        plan = c.call("execute", to_deg=GOAL_DEG, motion=motion)
        time.sleep(0.45)  # at speed on the first line (the motion takes ~1.7-2.2 s)
        assert c.call("pause")["plan_id"] == plan["plan_id"]
        st = wait_status(c, lambda s: s["state"] == "PAUSED")
        paused = st["paused"]
        assert paused["plan_id"] == plan["plan_id"] and paused["braking_computed_s"] > 0.05, paused
        assert (st.get("last_result") or {}).get("plan_id") != plan["plan_id"]  # not over: no result
        with pytest.raises(DaemonError, match=r"execute refused: PAUSED \(p1\); resume or stop first"):
            c.call("execute", to_deg=plan["start_deg"])
        with pytest.raises(DaemonError, match="pause refused: already paused"):
            c.call("pause")
        time.sleep(0.3)  # held
        held = c.call("status")
        assert held["state"] == "PAUSED"
        assert np.abs(np.subtract(held["position_deg"], paused["at_deg"])).max() < 0.05  # the arrival band
        rest = c.call("resume")
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        result = st["last_result"]
        assert result["outcome"] == "done" and result["pauses"] == 1, result
        assert st["state"] == "IDLE"
        assert np.abs(np.subtract(st["position_deg"], GOAL_DEG)).max() < 0.05
        time.sleep(0.5)  # the records are closed in the background
    first, second = sorted(d.records.glob("*.mcap"))
    records, complete = read_records(first)
    assert complete
    pause_ev = next(e for e in iter_topic(records, "/events") if e["event"] == "pause")
    states = list(iter_topic(records, "/joint_states"))
    rest_ns = _rest_after(states, pause_ev["at_ns"])
    braked_s = (rest_ns - pause_ev["at_ns"]) * 1e-9
    tick_s = PERIOD_S[backend]
    expected_s = pause_ev["braking_s"] + APPLIED_LATER_TICKS[backend] * tick_s
    assert abs(braked_s - expected_s) <= 2 * tick_s, (braked_s, pause_ev["braking_s"])
    # The motion's time: to the pause, its brake, and the rest from rest, each as computed (the
    # brake's end as the drive makes it, a period late on the MK2 stream, as above).
    computed = (pause_ev["at_ns"] - pause_ev["start_ns"]) * 1e-9 + expected_s + rest["computed_s"]
    measured = (rest_ns - pause_ev["start_ns"]) * 1e-9 + result["measured_s"]
    assert abs(measured / computed - 1.0) < 0.01, (measured, computed)
    assert_setpoints_within_bounds(records)
    records, complete = read_records(second)
    assert complete and any(e["event"] == "resume" for e in iter_topic(records, "/events"))
    assert_setpoints_within_bounds(records)


def test_program_mode_pauses_with_the_controllers_abort_and_resumes_with_an_upload_of_the_rest(tmp_path):
    """At 9600 baud the controller runs the motion: the pause is its abort along the line, and the
    rest goes up as a new program when resumed (its upload is the resume's start latency)."""
    with pickd_on(tmp_path, "mk2-program") as (d, c):
        plan = c.call("execute", to_deg=GOAL_DEG, motion="stops")
        # MOVING from the start of the upload: the arm moves once the controller has the points
        wait_status(c, lambda s: np.abs(np.subtract(s["position_deg"], plan["start_deg"])).max() > 5.0)
        c.call("pause")
        st = wait_status(c, lambda s: s["state"] == "PAUSED")
        assert st["paused"]["plan_id"] == plan["plan_id"]
        here = st["position_deg"]
        assert np.abs(np.subtract(here, plan["start_deg"])).max() > 1.0  # it had moved
        c.call("resume")
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        result = st["last_result"]
        assert result["outcome"] == "done" and result["pauses"] == 1, result
        assert np.abs(np.subtract(st["position_deg"], GOAL_DEG)).max() < 0.05
        assert result["start_latency_s"] > 0.3  # the rest's points went up the 9600 baud line first


def _cycle_at(c, want) -> dict:
    """The status once `want(status, the cycle's current step)` holds while the cycle runs."""

    def at(s):
        cyc = s.get("cycle") or {}
        return cyc.get("state") == "running" and cyc.get("current") is not None and want(s, cyc["current"]["step"])

    return wait_status(c, at)


def test_a_pick_cycle_paused_within_a_motion_and_between_steps_resumes_where_it_was(tmp_path):
    """Within a motion: the arm rests on its path, the cycle waits (no timeout, no fault), and
    the motion's rest runs on resume; between steps (the gripper closing): the step finishes, the
    cycle holds before its next one, the fruit held. Every fruit is picked."""
    with pickd_on(tmp_path, "sim") as (d, c):
        cycle_id = c.call("pick", fruits="all")["cycle_id"]
        _cycle_at(c, lambda s, step: s["state"] == "MOVING" and "transfer" in step.split("+"))
        time.sleep(0.3)
        c.call("pause")
        st = wait_status(c, lambda s: s["state"] == "PAUSED")
        time.sleep(1.0)  # paused: the cycle waits
        st = c.call("status")
        assert st["state"] == "PAUSED" and st["cycle"]["state"] == "running", st.get("cycle")
        c.call("resume")
        st = _cycle_at(c, lambda s, step: s["state"] == "IDLE" and step == "close")
        reply = c.call("pause")
        assert reply["between_steps"] and reply["cycle_id"] == cycle_id
        time.sleep(1.0)  # the close ends; the retreat waits for the resume
        st = c.call("status")
        assert st["state"] == "PAUSED" and st["gripper"] == "holding", (st["state"], st.get("gripper"))
        assert st["at_rest"]
        c.call("resume")
        st = wait_status(c, lambda s: (s.get("cycle") or {}).get("state") == "done", timeout_s=60)
        cyc = st["cycle"]
        assert cyc["picked"] == len(st["scene"]["fruits"]), cyc


def test_pause_resume_speed_and_replace_are_refused_in_fault_with_the_reason_and_change_nothing(tmp_path):
    import os
    import signal

    with pickd_on(tmp_path, "sim") as (d, c):
        os.kill(d.rt_pid(), signal.SIGSTOP)  # a dead loop: FAULT
        time.sleep(0.8)
        os.kill(d.rt_pid(), signal.SIGCONT)
        wait_status(c, lambda s: s["state"] == "FAULT")
        for op, fields in (
            ("pause", {}),
            ("resume", {}),
            ("speed", {"override": 0.5}),
            ("execute", {"to_deg": GOAL_DEG, "replace": True}),
        ):
            with pytest.raises(DaemonError, match=r"refused: in FAULT \(.*\); reset first") as exc:
                c.call(op, **fields)
            assert exc.value.exit_code == 4, op
        st = c.call("status")
        assert st["speed_override"] == 1.0 and "paused" not in st and st["state"] == "FAULT"
