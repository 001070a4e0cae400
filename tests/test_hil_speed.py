"""The speed override on a running motion (issue #32), on every streamed backend: the motion goes
on from a row ahead at the new bounds, with no stop, and the rest of it takes its re-timed
duration; every setpoint the tick sent (the record, at the loop rate) within the joints' bounds,
and, once the brake onto them is over, within the override's. Refusals name the reason and change
nothing."""

from __future__ import annotations

import time

import numpy as np
import pytest

from daemon.cli.client import DaemonError
from daemon.cli.logtools import plot, summarize
from daemon.runtime.record import iter_topic, read_records
from tests.support.bounds import assert_setpoints_within_bounds
from tests.support.processes import pickd_on, wait_status
from tests.test_scene_update import GOAL_DEG

pytestmark = pytest.mark.hil


def _result_and_record(c, d, plan_id: str, goal_deg) -> tuple[dict, object, list]:
    """The motion's result once it ended at `goal_deg`, and its record (path, messages)."""
    st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan_id)
    result = st["last_result"]
    assert result["outcome"] == "done", result
    assert np.abs(np.subtract(st["position_deg"], goal_deg)).max() < 0.05
    time.sleep(0.5)  # the record is closed in the background
    (path,) = sorted(d.records.glob("*.mcap"))
    records, complete = read_records(path)
    assert complete
    return result, path, records


def _rest_on_time(records, result: dict, event: str) -> dict:
    """The hand-over's event; the motion's rest after it took its computed time within 1%."""
    ev = next(e for e in iter_topic(records, "/events") if e["event"] == event)
    rest_measured_s = (ev["start_ns"] - ev["at_ns"]) * 1e-9 + result["measured_s"]
    assert abs(rest_measured_s / ev["rest_computed_s"] - 1.0) < 0.01, (rest_measured_s, ev["rest_computed_s"])
    return ev


def _never_at_rest_between(records, at_ns: int) -> None:
    """No instant at rest between the start (after its lead) and the goal, the hand-over inside."""
    sps = [s for s in iter_topic(records, "/setpoints") if s["phase"] == "segment"]
    t = np.array([s["t_ns"] for s in sps])
    v = np.abs([s["velocity_deg_s"] for s in sps])
    going = t[v.max(axis=1) > 0]  # after the start's lead (the drive's buffer filled at rest)
    moving = (t > going[0] + 0.1e9) & (t < going[-1] - 0.1e9)
    assert v[moving].max(axis=1).min() > 1.0
    assert moving[np.searchsorted(t, at_ns)]


@pytest.mark.parametrize("backend", ["sim", "mk2-stream", pytest.param("canopen", marks=pytest.mark.can)])
def test_speed_half_mid_motion_runs_the_rest_in_its_re_timed_duration_within_the_bounds(tmp_path, backend):
    with pickd_on(tmp_path, backend) as (d, c):
        with pytest.raises(DaemonError, match=r"speed override: 1.5 is outside \[0.05, 1.0\]"):
            c.call("speed", override=1.5)
        plan = c.call("execute", to_deg=GOAL_DEG, motion="smooth")
        time.sleep(0.15)
        reply = c.call("speed", override=0.5)
        assert reply["running"] == "timed again" and reply["was"] == 1.0, reply
        result, path, records = _result_and_record(c, d, plan["plan_id"], GOAL_DEG)
        assert c.call("status")["speed_override"] == 0.5
    ev = _rest_on_time(records, result, "retimed")
    # pickctl log: the motion's computed time as it ended, the change said, the plot marks it
    summary = summarize(path)
    assert summary["computed_s"] == pytest.approx(result["computed_s"])
    assert any(line.startswith("speed 0.5: the rest timed again") for line in summary["operator"]), summary
    assert plot(path, tmp_path / "motion.png").stat().st_size > 10_000
    assert assert_setpoints_within_bounds(records) > 300
    _never_at_rest_between(records, ev["at_ns"])  # the hand-over does not stop the arm
    # the brake onto the slower bounds is over within half the rest: then within the override's
    assert assert_setpoints_within_bounds(records, 0.5, ev["at_ns"] + int(0.5 * ev["rest_computed_s"] * 1e9)) > 100


def test_speed_is_refused_in_fault_while_stopping_and_where_the_line_ends_too_soon_changing_nothing(tmp_path):
    with pickd_on(tmp_path, "sim") as (d, c):
        plan = c.call("execute", to_deg=GOAL_DEG, motion="stops")
        time.sleep(0.5)  # the first line ends within the hand-over's reach
        with pytest.raises(DaemonError, match=r"speed refused: motion p1's line ends within [0-9.]+ s") as exc:
            c.call("speed", override=0.5)
        assert exc.value.exit_code == 4
        c.call("stop")
        with pytest.raises(DaemonError, match="speed refused: the motion is stopping"):
            c.call("speed", override=0.5)
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        assert st["speed_override"] == 1.0  # nothing changed
        assert c.call("speed", override=0.25)["speed_override"] == 0.25  # idle: for the plans to come
        slow = c.call("plan", to_deg=plan["start_deg"], motion="stops")
        assert c.call("status")["speed_override"] == 0.25
        assert slow["motion_time_s"] > 3.0 * plan["motion_time_s"] * 0.5  # timed at a quarter of the speed


NEW_GOAL_DEG = [60.0, -70.0, 70.0, 60.0, 20.0]


@pytest.mark.parametrize("backend", ["sim", "mk2-stream", pytest.param("canopen", marks=pytest.mark.can)])
def test_a_new_goal_mid_transfer_is_handed_over_without_stopping_and_reached(tmp_path, backend):
    with pickd_on(tmp_path, backend) as (d, c):
        with pytest.raises(DaemonError, match="replace refused: no motion under way to time again") as exc:
            c.call("execute", to_deg=NEW_GOAL_DEG, replace=True)
        assert exc.value.exit_code == 4
        plan = c.call("execute", to_deg=GOAL_DEG, motion="smooth")
        time.sleep(0.1)
        new = c.call("execute", to_deg=NEW_GOAL_DEG, replace=True)
        assert new["plan_id"] == plan["plan_id"] and new["replaced"], new
        result, path, records = _result_and_record(c, d, plan["plan_id"], NEW_GOAL_DEG)
    ev = _rest_on_time(records, result, "replaced")
    assert assert_setpoints_within_bounds(records) > 300
    _never_at_rest_between(records, ev["at_ns"])


def test_program_mode_refuses_a_live_speed_change_and_takes_a_new_goal_as_a_stop_and_an_upload(tmp_path):
    """At 9600 baud the controller runs each motion as it was uploaded: a speed change while it
    moves is refused (nothing changed); a new goal stops it on its path and the new motion,
    planned from there, goes up (docs/execution.md)."""
    with pickd_on(tmp_path, "mk2-program") as (d, c):
        plan = c.call("execute", to_deg=GOAL_DEG, motion="smooth")
        wait_status(c, lambda s: np.abs(np.subtract(s["position_deg"], plan["start_deg"])).max() > 5.0)
        with pytest.raises(DaemonError, match=r"speed refused: the controller runs the motion as it was uploaded"):
            c.call("speed", override=0.5)
        new = c.call("execute", to_deg=NEW_GOAL_DEG, replace=True)
        assert new["stopped_first"] and new["plan_id"] != plan["plan_id"], new
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == new["plan_id"], timeout_s=60)
        assert st["last_result"]["outcome"] == "done", st["last_result"]["fault"]
        assert np.abs(np.subtract(st["position_deg"], NEW_GOAL_DEG)).max() < 0.05
        assert st["speed_override"] == 1.0
