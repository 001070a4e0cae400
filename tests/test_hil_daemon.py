"""Hardware-in-the-loop: pickd and pickctl as real processes on the simulated MK2."""

import json
import os
import signal
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.runtime.record import iter_topic, read_records
from tests.support.cycle_time import check_cycle_time
from tests.support.processes import DaemonProcess
from tests.support.settle import settled

pytestmark = pytest.mark.hil


@pytest.fixture
def daemon(tmp_path):
    d = DaemonProcess(tmp_path)
    yield d
    d.stop()


def test_default_pick_end_to_end(daemon):
    r = daemon.pickctl("execute", "--to-fruit", "tomato-1", "--json")
    assert r.returncode == 0, r.stderr + daemon.log_path.read_text()
    result = json.loads(r.stdout)
    assert result["outcome"] == "done" and result["fault"] is None
    assert abs(result["measured_s"] - result["computed_s"]) <= 0.03 * result["computed_s"]
    assert settled(result["final_error_counts"])
    # The record, read back with the mcap library's indexed reader.
    path = result["record"]
    deadline = time.monotonic() + 10
    while not read_records(path)[1] and time.monotonic() < deadline:
        time.sleep(0.05)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {
            ch.topic: summary.statistics.channel_message_counts.get(cid, 0) for cid, ch in summary.channels.items()
        }
        schemas = {ch.topic: summary.schemas[ch.schema_id].encoding for ch in summary.channels.values()}
        meta = list(reader.iter_metadata())
    assert set(counts) == {"/setpoints", "/joint_states", "/plan", "/events", "/tf", "/scene", "/cloud", "/log"}
    assert counts["/scene"] == 1 and counts["/cloud"] == 0  # the default scene has no clouds
    assert {schemas[t] for t in ("/setpoints", "/joint_states", "/plan", "/events")} == {"jsonschema"}
    assert {schemas[t] for t in ("/tf", "/scene", "/cloud", "/log")} == {
        "protobuf"
    }  # Foxglove's schemas (docs/records.md)
    assert counts["/setpoints"] == counts["/joint_states"] == counts["/tf"] > 200  # one of each per 4 ms tick
    assert counts["/scene"] == 1 and counts["/log"] == counts["/events"]
    assert counts["/plan"] == 1 and counts["/events"] >= 2
    ticks_expected = (result["measured_s"] + 0.2) * 250  # the motion plus the final settle
    assert abs(counts["/setpoints"] - ticks_expected) < 0.25 * ticks_expected
    assert meta and "wall_clock_start" in meta[0].metadata
    records, complete = read_records(path)
    assert complete and not any(e["event"] == "fault" for e in iter_topic(records, "/events"))
    st = daemon.pickctl("status", "--json")
    status = json.loads(st.stdout)
    assert status["state"] == "IDLE" and status["last_result"]["plan_id"] == result["plan_id"]


def test_bad_requests_get_structured_errors_and_the_daemon_keeps_serving(daemon):
    with daemon.client() as c:
        f = c._file
        cases = [
            (b"{not json\n", "malformed"),
            (b"[1, 2]\n", "malformed"),
            (b'{"id": 1, "op": "dance"}\n', "unknown_op"),
            (b'{"id": 2, "op": "plan", "to_deg": [200, 0, 0, 0, 0]}\n', "invalid_goal"),
            (b'{"id": 3, "op": "plan", "to_xyz": [0.75, -0.25, 0.0]}\n', "invalid_goal"),
            (b'{"id": 4, "op": "plan", "to_xyz": [3, 0, 0]}\n', "unreachable"),
            (b'{"id": 5, "op": "execute", "plan_id": "p99"}\n', "unknown_plan"),
            (b'{"id": 6, "op": "scene.set", "scene": {"obstacle": [{"name": "x"}]}}\n', "bad_input"),
        ]
        for line, code in cases:
            f.write(line)
            f.flush()
            reply = json.loads(f.readline())
            assert reply["ok"] is False and reply["error"]["code"] == code, reply
        msgs = []
        for rid in (2, 3):
            f.write(
                json.dumps(
                    {
                        "id": rid,
                        "op": "plan",
                        **({"to_deg": [200, 0, 0, 0, 0]} if rid == 2 else {"to_xyz": [0.75, -0.25, 0.0]}),
                    }
                ).encode()
                + b"\n"
            )
            f.flush()
            msgs.append(json.loads(f.readline())["error"]["message"])
        assert msgs[0] == "goal joint 1 = 200.000 deg is outside [-152.5, 152.5] deg"
        assert "in collision in every arm configuration" in msgs[1] and "plant-a" in msgs[1]
        assert c.call("status")["state"] == "IDLE"  # still serving, on the same connection
    assert daemon.proc.poll() is None


def test_stop_through_pickctl(daemon):
    r = daemon.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait")
    assert r.returncode == 0, r.stderr
    time.sleep(0.3)
    assert daemon.pickctl("stop").returncode == 0
    with daemon.client() as c:
        deadline = time.monotonic() + 10
        while (st := c.call("status"))["state"] != "IDLE" and time.monotonic() < deadline:
            time.sleep(0.05)
    assert st["last_result"]["outcome"] == "stopped"
    assert np.max(np.abs(st["velocity_deg_s"])) < 0.6  # at rest: the estimate dithers by ~a count per 2 ms


def test_a_real_time_process_stalled_mid_move_leaves_the_motion_as_computed(daemon):
    """The loop stood still for 25 ms mid-move (SIGSTOP: what a loaded machine did to it, docs/
    execution.md): the simulated drive ran the look-ahead rows it had been handed, the loop took
    the line up again where the clock was, and the pick is done in its computed time."""
    rt = daemon.rt_pid()
    with daemon.client() as c:
        plan = c.call("execute", to_deg=[40, -115, 60, 140, 20])  # one line, 0.89 s
        # Late in its braking, where a drive extrapolating the last setpoint overshoots the most
        # (+7.8% without the look-ahead) but ending well before the arrival, which a stalled loop
        # would see late whatever the drive did. Timed from the motion's own clock (its elapsed
        # time in status), not from the reply: on a loaded machine the reply itself comes late.
        motion = c.call("status")["motion"]
        time.sleep(max(0.0, plan["motion_time_s"] - 0.085 - motion["elapsed_s"]))
        os.kill(rt, signal.SIGSTOP)
        time.sleep(0.025)
        os.kill(rt, signal.SIGCONT)
        deadline = time.monotonic() + 10
        while (st := c.call("status"))["state"] != "IDLE" and time.monotonic() < deadline:
            time.sleep(0.05)
    result = st["last_result"]
    assert result["outcome"] == "done" and result["fault"] is None, result
    late_ms = max(s["lateness_us"] for s in iter_topic(_record(daemon, result), "/setpoints")) * 1e-3
    assert late_ms >= 15.0, late_ms  # the stall is in the record
    assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, (result, late_ms)


def _record(daemon, result):
    deadline = time.monotonic() + 10
    while not (got := read_records(result["record"]))[1] and time.monotonic() < deadline:
        time.sleep(0.05)
    return got[0]


def test_sigkill_mid_motion_leaves_a_readable_log(daemon, tmp_path):
    r = daemon.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait")
    assert r.returncode == 0, r.stderr
    time.sleep(0.8)
    workers = _children(daemon.proc.pid)
    assert workers  # the planning worker process
    daemon.stop(signal.SIGKILL)
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers), "the planning worker outlived the killed daemon"
    (path,) = list(daemon.records.glob("*.mcap"))
    records, complete = read_records(path)
    assert not complete
    n = sum(1 for r in records if r.topic == "/setpoints")
    assert n >= 0.8 * 250 - 0.3 * 250  # at most ~0.25 s lost (flush interval) of 0.8 s streamed
    summary = __import__("subprocess").run(
        [str(daemon.proc.args[0]).replace("pickd", "pickctl"), "log", "summary", str(path)],
        capture_output=True,
        text=True,
    )
    assert summary.returncode == 0 and "CUT OFF" in summary.stdout and "/setpoints" in summary.stdout


def _children(pid):
    import pathlib

    out = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_scene_from_a_vision_system_then_home(daemon):
    scene = {
        "name": "row-7",
        "obstacle": [
            {"name": "stem", "polygon": [[0.62, -0.04], [0.68, -0.04], [0.68, 0.04], [0.62, 0.04]], "z": [-0.9, 1.2]}
        ],
        "fruit": [{"name": "cherry", "position": [0.5, -0.3, 0.0]}],
    }
    with daemon.client() as c:
        old = c.call("plan", to_deg=[30, -80, 80, 90, 0])
        result = c.call("scene.set", scene=scene)
        assert result["name"] == "row-7" and result["version"] == 2 and result["warning"] is None
        st = c.call("status")
        assert st["scene"] == {"name": "row-7", "version": 2, "fruits": ["cherry"]}
        reply = c.request("execute", plan_id=old["plan_id"])
        assert reply["error"]["code"] == "stale_plan" and "version 1" in reply["error"]["message"]
    r = daemon.pickctl("execute", "--to-fruit", "cherry", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["outcome"] == "done"
    r = daemon.pickctl("home", "--json")
    assert r.returncode == 0, r.stderr
    with daemon.client() as c:
        assert np.allclose(c.call("status")["setpoint_deg"], [0, -90, 90, 90, 0], atol=1e-6)


def test_pickctl_reports_refusals_with_exit_codes(daemon):
    r = daemon.pickctl("execute", "p42")
    assert r.returncode == 4 and "plan 'p42' does not exist" in r.stderr
    r = daemon.pickctl("execute", "--to", "200,0,0,0,0")
    assert r.returncode == 2 and "goal joint 1 = 200.000 deg is outside" in r.stderr
    r = daemon.pickctl("reset")
    assert r.returncode == 0 and "not in FAULT" in r.stdout
    r = __import__("subprocess").run(
        [str(daemon.proc.args[0]).replace("pickd", "pickctl"), "status", "--socket", str(daemon.tmp / "nobody.sock")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and "no pickd is listening on" in r.stderr


@pytest.mark.long
def test_pick_all_end_to_end(daemon):
    """The pick cycle's acceptance in the sim backend: every fruit picked and released at the
    drop, measured within 3% of computed (or less by its stops: the drive's buffer lets the arm
    come to rest sooner than the paper's 0.2 s), the cycle and every motion in readable records."""
    r = daemon.pickctl("pick", "--all", "--json", timeout=300)
    assert r.returncode == 0, r.stderr + daemon.log_path.read_text()[-3000:]
    cyc = json.loads(r.stdout)
    assert cyc["state"] == "done" and cyc["picked"] == 3 and cyc["skipped"] == []
    assert check_cycle_time(cyc) is None, (check_cycle_time(cyc), cyc)
    assert "fruit" in r.stderr and all(f"{f} " in r.stderr for f in cyc["order"])  # per-fruit progress
    for f in cyc["fruits"]:
        assert [s["step"] for s in f["steps"]][-1] == "open" and f["steps"][-1]["outcome"] == "open"
    st = daemon.pickctl("status")
    assert st.returncode == 0 and "cycle 1 done: 3 picked, 0 skipped" in st.stdout and "gripper open" in st.stdout
    # The first fruit's transfer starts once its steps up to the retreat are planned: before its
    # to-drop is, which the planning worker (a process of its own) plans meanwhile.
    log = daemon.log_events()
    started = next(i for i, e in enumerate(log) if e.get("event") == "state" and e.get("to_state") == "MOVING")
    planned = next(i for i, e in enumerate(log) if e.get("event") == "fruit_start")
    assert log[planned]["fruit"] == cyc["order"][0] and started < planned, log[started : planned + 1]
    # the cycle's own record: its steps and the gripper's events
    daemon.stop()
    (path,) = daemon.records.glob("*-cycle1.mcap")
    records, complete = read_records(path)
    assert complete
    events = list(iter_topic(records, "/events"))
    names = [e["event"] for e in events]
    assert names.count("fruit_picked") == 3 and names[-1] == "cycle_end"
    grips = [(e["action"], e["outcome"]) for e in events if e["event"] == "grip_end"]
    assert grips == [("close", "holding"), ("open", "open")] * 3
    # and every motion its own record, complete (flowing: two a fruit, into the grasp and out to the drop)
    motions = [p for p in daemon.records.glob("*.mcap") if "cycle" not in p.name]
    assert len(motions) == 6 and all(read_records(p)[1] for p in motions)


def test_a_smooth_multi_segment_pick_takes_its_computed_time(daemon):
    """#13's acceptance in the sim backend: a pick through via points without stopping, measured
    within 1% of computed (only the final stop settles)."""
    plan = json.loads(daemon.pickctl("plan", "--daemon", "--to-fruit", "tomato-1", "--json").stdout)
    assert plan["motion"] == "smooth" and len(plan["waypoints_deg"]) >= 3 and len(plan["segments"]) == 1
    r = daemon.pickctl("execute", plan["plan_id"], "--json")
    assert r.returncode == 0, r.stderr + daemon.log_path.read_text()[-2000:]
    result = json.loads(r.stdout)
    assert result["outcome"] == "done" and abs(result["measured_s"] / result["computed_s"] - 1) <= 0.01, result
    # the stops the paper needed are gone: the same path with stops takes longer
    stops = json.loads(daemon.pickctl("plan", "--to-fruit", "tomato-1", "--motion", "stops", "--json").stdout)
    assert result["computed_s"] < stops["motion_time_s"] - 0.2
