"""pickd on the MK2 serial backend against the simulated firmware (`python -m firmware_sim --pty`)
on a real pseudo-terminal, in stream mode (115200 baud, 200 Hz) and program mode (9600 baud)."""

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from itertools import pairwise

import numpy as np
import pytest
import serial

from mk2spec import protocol as wire
from mk2spec.robot import default_profile as d_profile
from tests.support.hogs import cpu_hogs
from tests.support.processes import DaemonProcess, FirmwareProcess, point_link
from tests.support.settle import settled

pytestmark = pytest.mark.hil


class Firmware(FirmwareProcess):
    def __init__(self, *flags):
        super().__init__("--pty", "PTY", *flags)


# The simulated controller is a Python process sharing two cores with pytest, pickd and its
# planner; a real MK2 answers within milliseconds, so the cart keeps the 0.1 s default.
REPLY_TIMEOUT_S = 0.3
COMMAND_TIMEOUT_S = 2.0  # hal.mk2's default, not set here


@contextlib.contextmanager
def _pickd_on_pty(tmp_path, fw_flags=(), **daemon_kw):
    """The simulated firmware on a pty and pickd on it; both stopped afterwards, whatever happened."""
    fw = Firmware(*fw_flags)
    try:
        d = _daemon(tmp_path, fw, **daemon_kw)
        try:
            yield fw, d
        finally:
            d.stop()
    finally:
        fw.stop()


def _daemon(tmp_path, fw, rate_hz=200, mode="stream", planner="", mk2=""):
    baud = 115200 if mode == "stream" else 9600
    config = (
        f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{fw.device}"\nbaud = {baud}\nmode = "{mode}"\n'
        f"reply_timeout_s = {REPLY_TIMEOUT_S}\n{mk2}[loop]\nrate_hz = {rate_hz}\n"
        + (f"[planner]\n{planner}\n" if planner else "")
    )
    return DaemonProcess(tmp_path, config=config)


@pytest.mark.parametrize("mode", ["stream", "program"])
def test_the_default_pick_over_the_pty_takes_its_computed_time(tmp_path, mode):
    """The acceptance of the serial link: measured within 3% of computed, final error <= 2 counts."""
    with _pickd_on_pty(tmp_path, mode=mode) as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and settled(result["final_error_counts"])
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
        with d.client() as c:
            st = c.call("status")
        link = st["hal"]["link"]
        assert st["hal"]["backend"] == "mk2"
        if mode == "stream":
            assert link["states"] > 0.9 * link["frames_sent"] > 100
        else:  # every point went up the 9600-baud line; the states are the polls' answers
            assert link["uploads"] == 1 and link["points_uploaded"] >= 5 and link["states"] > 5
            assert "frames_sent" not in link
            (up,) = [e for e in d.log_events() if e.get("event") == "link_uploaded"]
            # Staged when planned, its upload began before the run was asked for (0.2 s before, in a
            # CI run): the points took the line's time (35 bytes a point at least), the run waited less.
            assert up["points"] == link["points_uploaded"] and 0 < up["waited_s"] < 5
            assert up["points_s"] >= 0.9 * up["points"] * 35 * 10 / 9600
    # A shutdown (SIGTERM) ends the loop's ticks on purpose: no stall, no fault in the log (program
    # mode's shutdown outlasted dead_after_s, and every stop of it logged 'rt_stalled' and a FAULT).
    events = [e.get("event") for e in d.log_events()]
    assert events[-1] == "stopped" and "fault" not in events and "rt_stalled" not in events, events[-8:]


def test_a_stream_pick_over_the_pty_with_cpu_hogs_beside_it(tmp_path):
    """Stream mode at 200 Hz with two CPU-bound processes at normal priority beside pickd and the
    simulated controller: the pick is done as computed (the real-time process alone holds the
    tick; the link's reader is its only other thread)."""
    with cpu_hogs(2, seconds=300), _pickd_on_pty(tmp_path) as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
        result = json.loads(r.stdout)
        with d.client() as c:
            st = c.call("status")
    assert result["outcome"] == "done" and settled(result["final_error_counts"]), result
    assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
    assert st["state"] == "IDLE" and st["hal"]["link"]["frames_sent"] > 100


def _ask(port, text: str, timeout_s: float = 2.0) -> list[str]:
    """One command to the controller over the pty, its reply lines up to the prompt."""
    splitter, lines = wire.LineSplitter(), []
    port.write(wire.with_checksum(text))  # pickd left the controller refusing unchecked lines
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for raw in splitter.feed(port.read(port.in_waiting or 1)):
            msg = wire.parse_controller_line(raw)
            if isinstance(msg, wire.Prompt):
                return lines
            lines.append(raw.decode())
    raise AssertionError(f"no prompt after {text!r}: {lines}")


@pytest.mark.parametrize("mode", ["stream", "program"])
def test_host_silence_stops_the_arm_on_the_controller_side(tmp_path, mode):
    """pickd's real-time process frozen mid-move (SIGSTOP: no setpoint, no poll) for longer than any
    buffer: the controller stops the arm short of the goal by itself and latches why (asked over the
    pty afterwards, as a service technician would): in program mode its host watchdog (WATCHDOG), on
    the buffered stream its rows running dry (UNDERRUN, a stop along their path); pickd sees its
    loop stop ticking and faults. Program mode's host watchdog at 0.5 s here, half the shipped 1.0 s
    (HOST_WATCHDOG_S): this 0.8 s motion would end before 1.0 s of silence; a shorter patience is
    stricter, not wider."""
    goal_deg = 100.0
    mk2 = "host_watchdog_s = 0.5\n" if mode == "program" else ""
    with _pickd_on_pty(tmp_path, mode=mode, mk2=mk2) as (fw, d):
        rt = d.rt_pid()
        assert d.pickctl("execute", "--to", f"{goal_deg:g},-60,60,90,0", "--no-wait").returncode == 0
        _wait_moving(d)
        os.kill(rt, signal.SIGSTOP)
        time.sleep(1.0)
        with d.client() as c:
            st = c.call("status")
            assert st["state"] == "FAULT" and "has not ticked for" in st["fault"], st  # seen while still frozen
        os.kill(rt, signal.SIGCONT)
        with d.client() as c:
            _wait_fault(c)
        d.stop()  # frees the port
        with serial.Serial(fw.device, 115200 if mode == "stream" else 9600, timeout=0.05) as port:
            port.write(wire.ExitStream().encode())  # leave stream mode if the controller is still in it
            time.sleep(0.2)
            port.reset_input_buffer()
            _ask(port, "LINES 1")  # pickd left it on numbered lines: a technician turns them off first
            _ask(port, "NOECHO")
            (stat,) = _ask(port, "STAT")
            assert stat.endswith(" 08 UNDERRUN" if mode == "stream" else " 01 WATCHDOG"), stat
            bits = int(stat.split()[1], 16)
            assert bits & wire.ST_FAULT and not bits & wire.ST_MOVING

            def counts():
                (line,) = _ask(port, "LISTPV POSITION")
                return np.array([int(f.split(":")[1]) for f in line.split()])

            first = counts()
            time.sleep(0.2)
            assert np.max(np.abs(counts() - first)) <= 1  # at rest (the encoder dithers by a count)
            q_deg = np.degrees(first * d_profile().rad_per_count)
            assert np.max(np.abs(q_deg - [0, -90, 90, 90, 0])) > 5  # stopped part way ...
            assert np.max(np.abs(q_deg - [goal_deg, -60, 60, 90, 0])) > 5  # ... not at the goal


def test_the_next_pick_uploads_while_the_arm_moves(tmp_path):
    """Program mode: a plan made while the arm moves (from where this motion ends) has its points
    sent to the controller during the motion; executing it then only starts it."""
    with _pickd_on_pty(tmp_path, mode="program") as (fw, d):
        with d.client() as c:
            first = c.call("execute", to_fruit="tomato-2")
            _wait_moving(d, 5.0)
            second = c.call("plan", to_fruit="tomato-1")  # from tomato-2, where the arm is going
            assert np.allclose(second["start_deg"], first["goal_deg"])
            st = _wait_idle(c, 20)
            assert st["last_result"]["outcome"] == "done"
            time.sleep(1.5)  # the rest of the points, if the motion was shorter than their upload
        r = d.pickctl("execute", second["plan_id"], "--json")
        assert r.returncode == 0, r.stderr
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and settled(result["final_error_counts"])
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.05, result
        ups = [e for e in d.log_events() if e.get("event") == "link_uploaded"]
        # (The first: staged by its plan, but run at once: its points went up for the run or just
        # before it, whichever the worker took first.)
        assert len(ups) == 2 and ups[1]["staged"] is True, ups
        assert ups[1]["waited_s"] < 0.4 * ups[1]["points_s"], ups  # it waited for MOVES, not for the points


def test_an_upload_beside_the_moving_arm_through_a_joined_line_stands_and_runs_as_staged(tmp_path):
    """The next motion's points, sent while the arm moves, meet a line the noise joined with the
    next one (its CR lost: one garbled line). On numbered lines the controller refuses it by the
    first line's number (a checksum refusal: sent again) and the second, unanswered, goes again on
    its timeout with its own number: the staged upload stands, the running motion is not
    disturbed, and the next one runs on the staged points (its MOVES only) in its computed time.
    (Unnumbered, the upload failed and went again, whole, when its motion ran.)"""
    with _pickd_on_pty(tmp_path, fw_flags=("--join-line", "SETPV B1[3] "), mode="program") as (fw, d):
        with d.client() as c:
            # At full speed the first motion lasts 0.6 s, and in a CI run (two workers) the plan
            # below once returned after it had ended: its points then went up with the arm at
            # rest, not beside it (what this test is about). At half speed it lasts 1.2 s, behind
            # its own upload's 0.6 s; and the plan is asked for at once (not once the arm moved:
            # a CI run's plan then came back too late again, at half speed). Its staged upload
            # goes behind the run's points, as the arm starts.
            c.call("speed", override=0.5)
            c.call("execute", to_fruit="tomato-2")  # its points go into bank A
            second = c.call("plan", to_fruit="tomato-1")  # staged into bank B
            assert c.call("status")["state"] == "MOVING"  # beside the motion, before its end
            st = _wait_idle(c, 20)
            assert st["state"] == "IDLE" and st["last_result"]["outcome"] == "done", st
        r = d.pickctl("execute", second["plan_id"], "--json")
        assert r.returncode == 0, r.stderr
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and settled(result["final_error_counts"]), result
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.05, result
        events = d.log_events()
        refused = [e for e in events if e.get("event") == "link_checksum_retries"]
        assert refused and refused[0]["command"].startswith("SETPV B1[3] "), refused
        assert [e for e in events if e.get("event") == "link_line_resends"], "the joined second line"
        assert not [e for e in events if e.get("event") == "link_upload_retries"]
        assert [u["staged"] for u in events if u.get("event") == "link_uploaded"][1:] == [True]
        assert not [e for e in events if e.get("event") == "fault"]


def test_a_dimp_refused_for_its_checksum_goes_again_before_its_points(tmp_path):
    """The first upload's DIMP refused by the noise: sent again behind the points already in flight
    it would have found them refused (UNDEFINED VECTOR) or, on a vector left from before, cleared
    them (POINT NOT SET at MOVES; the CI soak found it). A DIMP goes alone, so the motion runs."""
    with _pickd_on_pty(tmp_path, fw_flags=("--corrupt-line", "DIMP A1 "), mode="program") as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and settled(result["final_error_counts"]), result
        events = d.log_events()
        retries = [e for e in events if e.get("event") == "link_checksum_retries"]
        assert retries and retries[0]["command"].startswith("DIMP A1 "), retries
        # the upload itself went through: no second one when the motion ran
        assert len([u for u in events if u.get("event") == "link_uploaded"]) == 1
        assert not [e for e in events if e.get("event") == "link_upload_retries"]


@pytest.mark.parametrize("motion", ["stops", "smooth"])
def test_a_stop_in_program_mode_halts_the_controller_on_its_path(tmp_path, motion):
    """The controller's A: the running motion slows down on its own path (a line of the paper's
    motion, the blended curve of a smooth one) until at rest, and nothing else runs."""
    with _pickd_on_pty(tmp_path, mode="program") as (fw, d):
        with d.client() as c:
            plan = c.call("plan", to_deg=[100, -60, 60, 90, 0], motion=motion)
        waypoints = np.array(plan["waypoints_deg"])
        assert d.pickctl("execute", plan["plan_id"], "--no-wait").returncode == 0
        _wait_moving(d, 20.0)
        with d.client() as c:
            # at once through the socket: `pickctl stop` is a fresh Python process, and on a loaded
            # machine its start outlasted the rest of the motion (CI: the arm at its goal, "stopped")
            c.call("stop")
            st = _wait_idle(c)
            assert st["state"] == "IDLE" and st["last_result"]["outcome"] == "stopped", st
            time.sleep(0.3)
            q = np.array(c.call("status")["position_deg"])
        # the distance to the path, at the nearest point on it: its lines, or its samples (4 ms apart)
        samples = np.array(plan["trajectory"]["positions_deg"])
        path = waypoints if motion == "stops" else samples
        off_path = []
        for a, b in pairwise(path):
            s = float(np.clip(np.dot(q - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1))
            off_path.append(np.max(np.abs(q - (a + s * (b - a)))))
        assert min(off_path) < 0.1, min(off_path)  # on the path the planner proved free
        assert not np.allclose(q, waypoints[-1], atol=1.0)  # and short of the goal
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")  # the next motion goes from there
        assert r.returncode == 0 and json.loads(r.stdout)["outcome"] == "done", r.stderr


def test_program_mode_lines_corrupted_on_the_way_up_are_refused_and_sent_again(tmp_path):
    """Line noise towards the controller: a line whose *HH fails is refused (never executed) and
    the driver sends it again; the pick is exactly what was planned."""
    with _pickd_on_pty(tmp_path, fw_flags=("--corrupt-input", "0.04", "--seed", "5"), mode="program") as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and settled(result["final_error_counts"])
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
        with d.client() as c:
            link = c.call("status")["hal"]["link"]
        assert link.get("checksum_retries", 0) >= 1, link
        assert any(e.get("event") == "link_checksum_retries" for e in d.log_events())


def test_corrupted_lines_are_rejected_counted_and_never_applied(tmp_path):
    with _pickd_on_pty(tmp_path, fw_flags=("--corrupt", "0.05", "--seed", "3")) as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["outcome"] == "done"
        with d.client() as c:
            link = c.call("status")["hal"]["link"]
        assert link.get("bad_checksum", 0) + link.get("naks", 0) > 5
        assert any(e.get("event", "").startswith("link_") for e in d.log_events())


def test_the_firmware_dying_mid_move_faults_the_daemon(tmp_path):
    with _pickd_on_pty(tmp_path) as (fw, d):
        r = d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait")
        assert r.returncode == 0, r.stderr
        time.sleep(0.3)
        fw.stop()  # the controller process dies mid-move
        with d.client() as c:
            st = _wait_fault(c)
            assert st["state"] == "FAULT"
            assert "link lost" in st["fault"] or "no state frame from the controller" in st["fault"]
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"  # nothing moves before reset


@pytest.mark.parametrize(
    "rate, buffer, message",
    [
        (250, "true", "(200 Hz at most with 46-byte state frames at 80% load)"),  # the buffered stream
        (250, "false", "(209 Hz at most with 44-byte state frames at 80% load)"),  # the plain one
    ],
)
def test_a_stream_rate_the_baud_cannot_carry_is_refused(tmp_path, rate, buffer, message):
    fw = Firmware()
    try:
        cfg = tmp_path / "c.toml"
        cfg.write_text(
            f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{fw.device}"\nbaud = 115200\nbuffer = {buffer}\n'
            f"[loop]\nrate_hz = {rate}\n"
        )
        r = subprocess.run(
            [sys.executable, "-m", "daemon.service.pickd", "--config", str(cfg), "--check-config"],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2
        assert f"hal.mk2.rate_hz: 250 Hz needs more than 115200 baud carries {message}" in r.stderr
    finally:
        fw.stop()


def _wait_fault(c, timeout_s: float = 10) -> dict:
    """The status once pickd is in FAULT (or the timeout has passed)."""
    deadline = time.monotonic() + timeout_s
    while (st := c.call("status"))["state"] != "FAULT" and time.monotonic() < deadline:
        time.sleep(0.05)
    return st


def _wait_idle(c, timeout_s: float = 10) -> dict:
    """The status once the motion is over (IDLE, no motion running)."""
    deadline = time.monotonic() + timeout_s
    while ((st := c.call("status")).get("motion") or st["state"] != "IDLE") and time.monotonic() < deadline:
        time.sleep(0.05)
    return st


def _wait_moving(d, away_deg: float = 10.0) -> None:
    """Until some joint has left its start by away_deg (program mode moves only after its upload)."""
    with d.client() as c:
        start = np.array(c.call("status")["position_deg"])
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if np.max(np.abs(np.array(c.call("status")["position_deg"]) - start)) > away_deg:
                return
            time.sleep(0.02)
    raise AssertionError("the arm did not move")


@pytest.mark.parametrize("mode", ["stream", "program"])
def test_reconnect_when_the_controller_is_back_and_move_only_after_reset(tmp_path, mode):
    link = tmp_path / "ttyMK2"  # a stable name for the port, as udev's /dev/serial/by-id gives
    fw = Firmware()
    point_link(link, fw.device)
    baud = 115200 if mode == "stream" else 9600
    config = (
        f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{link}"\nbaud = {baud}\nmode = "{mode}"\n'
        f"reconnect_max_s = 0.5\nreply_timeout_s = {REPLY_TIMEOUT_S}\n[loop]\nrate_hz = 200\n"
    )
    d = DaemonProcess(tmp_path, config=config)
    fw2 = None
    try:
        assert d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait").returncode == 0
        _wait_moving(d)
        point_link(link, None)  # unplugged: the name goes with the device
        fw.stop()  # killed mid-move
        with d.client() as c:
            _wait_fault(c)
            fw2 = Firmware()  # the controller is back, on another pty
            point_link(link, fw2.device)
            deadline = time.monotonic() + 10
            while c.call("status")["hal"]["link"].get("reconnects", 0) < 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            st = c.call("status")
            assert st["state"] == "FAULT" and st["hal"]["link"]["reconnects"] >= 1
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"  # not before reset
            # The reader may first have reopened the dead pty; an operator's reset is refused until
            # the set-up succeeds on the live one, and is then accepted.
            deadline = time.monotonic() + 15
            while (reply := c.request("reset"))["ok"] is not True and time.monotonic() < deadline:
                assert reply["error"]["code"] == "reset_refused" and "reset refused" in reply["error"]["message"]
                time.sleep(0.3)
            assert reply["ok"] and reply["result"]["reset"] is True
            assert np.allclose(c.call("status")["position_deg"], [0, -90, 90, 90, 0], atol=0.01)  # where it really is
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["outcome"] == "done"
    finally:
        d.stop()
        if fw2 is not None:
            fw2.stop()


def test_program_mode_refuses_a_trajectory_beyond_the_limits_before_sending_it():
    """The limit check where motions leave the daemon, on the real driver against the firmware."""
    from daemon.core.timing import time_path
    from hal import LimitViolation
    from hal.mk2.program import Mk2ProgramHardware

    profile = d_profile()
    fw = Firmware()
    hw = Mk2ProgramHardware(profile, url=fw.device, baud=9600, reply_timeout_s=REPLY_TIMEOUT_S)
    try:
        hw.configure()
        hw.activate()
        wp = np.radians([[0, -90, 90, 90, 0], [60, -60, 60, 90, 0]])
        fast = time_path(wp, 2 * profile.velocity_max_rad_s, 2 * profile.acceleration_max_rad_s2, 0.2)
        with pytest.raises(
            LimitViolation,
            match=r"segment 1 joint 1 needs [\d.]+ deg/s and \d+ deg/s\^2 "
            r"\(limits 150.0, 290\)",
        ):
            hw.trajectory_queue.run(fast, math.radians(0.05))
        outside = time_path(
            np.radians([[0, -90, 90, 90, 0], [400, -90, 90, 90, 0]]),
            profile.velocity_max_rad_s,
            profile.acceleration_max_rad_s2,
            0.2,
        )
        with pytest.raises(LimitViolation, match=r"waypoint 2 joint 1 = 400.000 deg is outside \["):
            hw.trajectory_queue.run(outside, math.radians(0.05))
        time.sleep(0.3)
        assert hw.stats().get("uploads", 0) == 0 and hw.read(0).program is None  # nothing went out
        ok = time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)
        hw.trajectory_queue.run(ok, math.radians(0.05))  # the same path within the limits is taken
        deadline = time.monotonic() + 15
        while not ((st := hw.read(0)).program and st.program.finished) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert st.program.finished and st.program.arrived_ns > st.program.started_ns
        assert abs((st.program.arrived_ns - st.program.started_ns) * 1e-9 / ok.motion_time_s - 1) < 0.03
        assert np.allclose(np.degrees(st.position_rad), [60, -60, 60, 90, 0], atol=0.01)
    finally:
        hw.shutdown()
        fw.stop()


def test_a_stop_during_the_upload_keeps_the_arm_where_it_is(tmp_path):
    """A stop while a motion's points go up, before its MOVES: the arm never moves. (Without the
    streamed start, which moves the arm before the last points are up: with point 1 set while idle
    and the fewest points, a long motion from rest starts ~0.3 s after it is asked for;
    tests/test_hil_streamed.py stops one of those.)"""
    with _pickd_on_pty(tmp_path, mode="program", mk2="streamed_start = false\n") as (fw, d):
        assert d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait").returncode == 0
        time.sleep(0.3)  # the upload of ~40 points takes over a second at 9600 baud
        assert d.pickctl("stop").returncode == 0
        with d.client() as c:
            st = _wait_idle(c)
            assert st["state"] == "IDLE" and st["last_result"]["outcome"] == "stopped", st
            time.sleep(1.5)  # long enough for any queued motion to have started
            st = c.call("status")
        assert np.allclose(st["position_deg"], [0, -90, 90, 90, 0], atol=0.01) and not st["hal"]["link"].get("uploads")


@pytest.mark.long
def test_pick_all_in_program_mode_over_the_pty(tmp_path):
    """The pick cycle at 9600 baud: motions uploaded (every one to come staged while one runs), the
    gripper's OPEN/CLOSE and its state in the polls; measured by the controller's stamps."""
    with _pickd_on_pty(tmp_path, mode="program") as (fw, d):
        r = d.pickctl("pick", "--all", "--json", timeout=300)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:]
        cyc = json.loads(r.stdout)
        assert cyc["state"] == "done" and cyc["picked"] == 3
        assert abs(cyc["measured_s"] / cyc["computed_s"] - 1) <= 0.03, [f["steps"] for f in cyc["fruits"]]
        deadline = time.monotonic() + 5  # the link's counters come with the tick's report, once a second
        with d.client() as c:
            while (link := c.call("status")["hal"]["link"])["gripper_commands"] < 6 and time.monotonic() < deadline:
                time.sleep(0.1)
        # Chained: every motion after the cycle's first one went onto the controller's queue behind
        # the step before it, the gripper actions too (docs/mk2-protocol.md, "Chaining"). Flowing,
        # a fruit is two motions: the transfer into the grasp, the way out to the drop.
        assert link["gripper_commands"] == 6 and link["uploads"] == 6 and link["queued_uploads"] == 5, link
        waits = [s["start_latency_s"] for f in cyc["fruits"] for s in f["steps"] if "plan_id" in s]
        assert len(waits) == 6 and all(w is not None and w >= 0 for w in waits), waits
        for f in cyc["fruits"]:
            closes = [s["duration_s"] for s in f["steps"] if s["step"] == "close"]
            assert closes and all(abs(t - 0.25) < 0.02 for t in closes), f["steps"]


@pytest.mark.long
def test_a_missed_grasp_halts_the_controllers_queue_and_the_cycle_goes_on(tmp_path):
    """Chained: a queued close that ends empty halts the controller's queue (the retreat must not
    start); the cycle opens and closes again, then queues the rest, or skips the fruit after the
    second miss and goes on with the others. Seed 239's first six closes (p = 0.3): miss, hold |
    miss, miss: skipped | miss, hold: a miss on the cycle's first fruit, its middle and its last."""
    picked, attempts = 2, [2, 2, 2]
    flags = ("--gripper-miss", "0.3", "--seed", "239")
    with _pickd_on_pty(tmp_path, fw_flags=flags, mode="program") as (fw, d):
        r = d.pickctl("pick", "--all", "--json", timeout=300)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:]
        cyc = json.loads(r.stdout)
        assert cyc["state"] == "done" and cyc["picked"] == picked, cyc
        assert [f["attempts"] for f in cyc["fruits"]] == attempts, cyc["fruits"]
        for f in cyc["fruits"]:
            kinds = [s["step"] for s in f["steps"]]
            # After every miss the gripper opened before the next close; the motions after a
            # missed close ran once, after the grasp (or, skipped, without the open at the drop).
            retreats = [k for k in kinds if "retreat" in k.split("+")]
            assert kinds.count("close") == f["attempts"] and len(retreats) == 1, kinds
            if f["outcome"] == "skipped":
                assert f["reason"] == "missed 2 time(s): the gripper closed empty"
                assert kinds[-1] == "detach+retreat+to-drop", kinds
            else:
                assert f["outcome"] == "picked" and kinds[-1] == "open"
            # the motions as the controller stamped them (the retries' gripper time is on top of the plan)
            assert abs(f["motions_measured_s"] / f["motions_computed_s"] - 1) <= 0.03, f
        dropped = [e for e in d.log_events() if e.get("event") == "motion_end" and e.get("outcome") == "dropped"]
        # Each first close that missed dropped the motion queued behind it (the detach, retreat
        # and to-drop, flowing as one); a second close goes with the arm at rest, nothing behind it.
        assert len(dropped) == sum(a > 1 for a in attempts), dropped


@pytest.mark.long
def test_the_chained_cycle_through_line_noise_both_ways_and_cpu_hogs(tmp_path):
    """The chained cycle on a noisy line (2% of the controller's frames garbled, 2% of the host's
    lines refused for their checksum: points, MOVES, QGRIP and MSTAT sent again) on a busy
    machine: every fruit picked, the motions as the controller stamped them within 3%. At 2% a
    cycle's ~150 frames and ~200 lines can come through clean (3-4 retries, 1-2 garbled frames in
    most runs, none in one CI run): the first QGRIP and the 40th frame are hit whatever the draws."""
    flags = (
        *("--corrupt", "0.02", "--corrupt-input", "0.02", "--seed", "4"),
        *("--corrupt-line", "QGRIP", "--corrupt-frame", "40"),
    )
    with cpu_hogs(2, seconds=300), _pickd_on_pty(tmp_path, fw_flags=flags, mode="program") as (fw, d):
        r = d.pickctl("pick", "--all", "--json", timeout=300)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:]
        cyc = json.loads(r.stdout)
        assert cyc["state"] == "done" and cyc["picked"] == 3, cyc
        assert abs(cyc["measured_s"] / cyc["computed_s"] - 1) <= 0.03, cyc
        with d.client() as c:
            link = c.call("status")["hal"]["link"]
        # the 40th frame hit: counted garbled or as a bad checksum, as the flipped byte fell (the
        # driver's own NOECHO echo counted one garbled line in every run before 23e81a8)
        hit = link.get("garbled", 0) + link.get("bad_checksum", 0)
        assert link["checksum_retries"] > 0 and hit > 0 and link["queued_uploads"] >= 5, link


@pytest.mark.long
# (A queued MOVES whose every answer is lost was the other case; flowing, a fruit's queued
# MOVES is its way out's streamed start, and that case ends in LATE POINT: docs/reliability.md.)
@pytest.mark.parametrize("muted", ["QGRIP CLOSE"])
def test_a_queued_item_whose_every_answer_is_lost_is_looked_up_by_its_id_and_the_cycle_goes_on(tmp_path, muted):
    """Numbered lines with queue ids: a fruit's queued close (QGRIP CLOSE, item 01) runs on the
    controller, but no answer to it, nor to any copy sent again, comes back. The driver asks the
    controller for that id (MSTAT), finds it taken, and the cycle goes on: the fruit picked, its
    drop and open after, nothing queued twice. (One fruit: the first one's items are the ones
    muted, the cycle's chaining is the same for each.)"""
    with _pickd_on_pty(tmp_path, fw_flags=("--mute-line", muted), mode="program") as (fw, d):
        r = d.pickctl("pick", "tomato-1", "--json", timeout=300)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:]
        cyc = json.loads(r.stdout)
        assert cyc["state"] == "done" and cyc["picked"] == 1, cyc
        assert [s["step"] for s in cyc["fruits"][0]["steps"]][-2:] == ["detach+retreat+to-drop", "open"], cyc
        # The host waits out the command's timeout (2 s, the shipped default) for the answer
        # before it asks; what is queued behind the item waits with it, and the arm may too.
        assert cyc["computed_s"] * 0.97 <= cyc["measured_s"] <= cyc["computed_s"] * 1.03 + COMMAND_TIMEOUT_S, cyc
        with d.client() as c:
            link = c.call("status")["hal"]["link"]
    assert link["answers_recovered"] == 1 and link.get("lines_lost", 0) == 0 and link["line_version"] == 2, link
    assert link["gripper_commands"] == 2 and link.get("unknown_items", 0) == 0, link
    checked = [e for e in d.log_events() if e.get("event") == "link_queue_item_checked"]
    assert len(checked) == 1 and checked[0]["state"] in ("Q", "R", "D"), checked


@pytest.mark.long
def test_a_stop_mid_cycle_drops_what_was_queued_on_the_controller(tmp_path):
    """Chained: a stop while the first fruit's retreat runs (its to-drop, open and maybe the next
    fruit queued behind it on the controller) stops the arm on its path, and nothing queued runs
    after: the arm stays where it stopped, every queued motion ends dropped."""
    with _pickd_on_pty(tmp_path, mode="program") as (fw, d):
        with d.client() as c:
            cycle_id = c.call("pick", fruits="all")["cycle_id"]
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                cur = (c.call("status").get("cycle") or {}).get("current") or {}
                if "retreat" in cur.get("step", "").split("+"):
                    break
                time.sleep(0.02)
            assert "retreat" in cur.get("step", "").split("+"), cur
            c.call("stop")
            st = _wait_idle(c, 15)
            assert st["state"] == "IDLE" and st["cycle"]["cycle_id"] == cycle_id, st
            deadline = time.monotonic() + 5
            while st["cycle"]["state"] not in ("stopped", "fault") and time.monotonic() < deadline:
                time.sleep(0.05)
                st = c.call("status")
            assert st["cycle"]["state"] == "stopped", st["cycle"]
            here = np.array(st["position_deg"])
            time.sleep(1.5)  # long enough for anything still queued to have started
            st = c.call("status")
        assert np.max(np.abs(np.array(st["position_deg"]) - here)) < 0.01 and st["state"] == "IDLE", st
        ends = [e for e in d.log_events() if e.get("event") == "motion_end"]
        outcomes = {e["label"]: e["outcome"] for e in ends}
        first = st["cycle"]["order"][0]
        # Flowing, the way out is one motion: stopped; whatever was queued behind it (the next
        # fruit's transfer, queued as this fruit's way out began) dropped, none run.
        assert outcomes[f"{first} detach+retreat+to-drop"] == "stopped", outcomes
        ran = {label for label, o in outcomes.items() if o not in ("stopped", "dropped")}
        assert ran == {f"{first} transfer+approach"} and list(outcomes.values()).count("stopped") == 1, outcomes
        # The next cycle starts with the fruit still held: it opens the gripper first (a queued
        # close from closed never moved the fingers, and timed out in every cycle after).
        assert st["gripper"] == "holding", st
        r = d.pickctl("pick", "--all", "--json", timeout=300)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:]
        again = json.loads(r.stdout)
        assert again["state"] == "done" and again["picked"] >= 2, again  # the stopped fruit is gone
        opened = [e for e in d.log_events() if e.get("event") == "gripper_opened_at_start"]
        assert [(e["was"], e["outcome"]) for e in opened] == [("holding", "open")], opened


def test_a_smooth_pick_in_program_mode_runs_as_one_motion(tmp_path):
    """Program mode: the smooth motion goes up as one vector of points and one MOVES, the
    controller runs it without stopping; measured within 1% of computed. The default planner
    (time optimization on): its shorter motions often end in joint 4's hard braking, which the
    profile's drive arrival keeps inside what the drive tracks into the arrival band
    (docs/motion-core.md, "The final settle")."""
    with _pickd_on_pty(tmp_path, mode="program") as (fw, d):
        for fruit in ("tomato-1", "tomato-2"):  # 3 and 4 waypoints from where the arm is
            plan = json.loads(d.pickctl("plan", "--daemon", "--to-fruit", fruit, "--json").stdout)
            assert plan["motion"] == "smooth" and len(plan["waypoints_deg"]) >= 3
            r = d.pickctl("execute", plan["plan_id"], "--json")
            assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
            result = json.loads(r.stdout)
            assert result["outcome"] == "done", result
            assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.01, result
        moves = [e for e in d.log_events() if e.get("event") == "link_uploaded"]
        assert moves and all(e["segments"] == 1 for e in moves)


def test_an_upload_cut_by_a_new_controller_does_not_outlive_the_recovery(tmp_path):
    """The controller replaced in the middle of a staged upload whose run was already asked for
    (bench.soak's controller_exit, 3 in 8 under CPU load before the fix): the old upload must not go
    on against the new controller after the recovery (its vectors were never defined there, every
    SETPV refused) and latch its failure into the recovered driver, which refused every reset."""
    from daemon.core.timing import time_path
    from hal.mk2.program import Mk2ProgramHardware

    profile = d_profile()
    link = tmp_path / "ttyMK2"
    fw = Firmware()
    point_link(link, fw.device)
    hw = Mk2ProgramHardware(
        profile,
        url=str(link),
        baud=9600,
        reply_timeout_s=REPLY_TIMEOUT_S,
        reconnect_max_s=0.25,
        max_point_interval_s=0.04,
        streamed_start=False,  # the run waits for the whole upload: it is asked for mid-upload
    )
    events = []
    hw.on_event = lambda event, **fields: events.append((event, fields))
    fw2 = None
    try:
        hw.configure()
        hw.activate()
        home = np.degrees(profile.home_rad)
        far = time_path(
            np.radians([home, home + [100, 20, -30, 60, 90], home]),
            profile.velocity_max_rad_s,
            profile.acceleration_max_rad_s2,
            0.2,
        )
        hw.trajectory_queue.stage("far", far)  # ~100 points: 4 s of line at 9600 baud
        time.sleep(0.3)
        hw.trajectory_queue.run(far, math.radians(0.05), key="far")
        time.sleep(0.5)
        point_link(link, None)  # unplugged: the name goes with the device
        fw.stop()  # mid-upload, the arm still at rest
        fw2 = Firmware()
        point_link(link, fw2.device)
        hw.on_error("the controller went away")
        deadline = time.monotonic() + 15
        while not hw.recover() and time.monotonic() < deadline:
            time.sleep(0.3)
        assert hw.lifecycle.value == "active"
        # Before the recovery the upload may have failed on the lost link (numbered lines ask a lost
        # answer again within the reply time, and the dead port refuses): said, and no more.
        before = [f["error"] for e, f in events if e == "link_program_failed"]
        assert all("link lost" in why for why in before), before
        recovered = len(events)
        time.sleep(4.0)  # as long as the old upload would have gone on
        # Before the fix: the old upload's next lines went to the new controller ("SETPV A1[14] ...
        # refused: *** SYNTAX ERROR"), and, the run it owed failing, latched into the driver.
        talked = [(e, f) for e, f in events[recovered:] if e in ("link_program_failed", "link_upload_retries")]
        st = hw.read(0)
        assert talked == [] and not st.faults
        # One refusal at most: the recovery's own ExitStream, which a controller not streaming
        # answers "*** SYNTAX ERROR"
        assert hw.stats().get("controller_errors", 0) <= 1, hw.stats()
        near = time_path(
            np.radians([home, home + [20, 0, 0, 0, 0]]),
            profile.velocity_max_rad_s,
            profile.acceleration_max_rad_s2,
            0.2,
        )
        hw.trajectory_queue.run(near, math.radians(0.05))
        deadline = time.monotonic() + 15
        while not ((st := hw.read(0)).program and st.program.finished) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert st.program.finished and np.allclose(np.degrees(st.position_rad), home + [20, 0, 0, 0, 0], atol=0.01)
    finally:
        hw.shutdown()
        fw.stop()
        if fw2 is not None:
            fw2.stop()
