"""The real-time process on its own: what happens to the arm when it dies, when the rest of
pickd freezes, when pickd itself dies under a pickctl, and when CPU hogs run beside it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from daemon.runtime.record import iter_topic, read_records
from tests.support.hogs import cpu_hogs
from tests.support.processes import BIN, DaemonProcess
from tests.support.settle import settled
from tests.support.steal import StealSampler

pytestmark = pytest.mark.hil


def _wait(predicate, timeout_s: float = 20.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _status(d: DaemonProcess) -> dict:
    with d.client() as c:
        return c.call("status")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead too
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_the_loop_process_killed_mid_motion_stops_the_arm_and_faults(tmp_path):
    """SIGKILL of the real-time process mid-move: the simulated controller runs the rows it holds
    (the span and the stop beyond it) and stops on the path (UNDERRUN) where they end before the
    goal, pickd goes to FAULT with the reason, the record ends readable with the fault, a new
    real-time process comes up in FAULT, and the arm moves again only after a reset."""
    d = DaemonProcess(tmp_path)
    try:
        rt = d.rt_pid()
        goal = [100.0, -60.0, 60.0, 90.0, 0.0]
        assert d.pickctl("execute", "--to", ",".join(map(str, goal)), "--no-wait").returncode == 0
        _wait(lambda: _status(d).get("motion", {}).get("elapsed_s", 0) > 0.3, what="the motion under way")
        os.kill(rt, signal.SIGKILL)
        st = _wait(lambda: (s := _status(d))["state"] == "FAULT" and s, what="FAULT")
        assert st["fault"] == "rt: the real-time process died (killed by signal 9)", st
        st = _wait(
            lambda: (s := _status(d)).get("loop", {}).get("pid") not in (None, rt) and s,
            what="a new real-time process",
        )
        assert st["state"] == "FAULT" and set(st.get("controller_faults") or ()) <= {"UNDERRUN"}, st
        result = st["last_result"]
        assert result["outcome"] == "fault" and "real-time process died" in result["fault"]
        records, complete = read_records(result["record"])
        assert complete  # pickd finished the file: the real-time process never owned it
        events = [m["event"] for m in iter_topic(records, "/events")]
        assert "fault" in events and events[-1] == "motion_end"
        # At rest where the rows it held ended (the goal, if they reached it): the controller did it on its own.
        st = _wait(lambda: (s := _status(d))["at_rest"] and s, what="the arm at rest")
        first = np.array(st["position_deg"])
        time.sleep(0.3)
        here = _status(d)
        assert np.max(np.abs(np.array(here["position_deg"]) - first)) < 0.01 and here["at_rest"]
        assert np.max(np.abs(first - [0, -90, 90, 90, 0])) > 5  # it went on after the host had gone
        r = d.pickctl("home")
        assert r.returncode == 4 and "in FAULT" in r.stderr  # refused until reset
        assert d.pickctl("reset").returncode == 0
        r = d.pickctl("home")
        assert r.returncode == 0, r.stderr
    finally:
        d.stop()


def test_pickd_frozen_mid_motion_does_not_delay_a_tick(tmp_path):
    """SIGSTOP of pickd's main process (server, supervisor, recorder) for 1 s mid-move: the motion
    ends as computed, no tick was late for it, and the record has every tick (they waited in the
    pipe)."""
    d = DaemonProcess(tmp_path)
    try:
        assert d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait").returncode == 0
        time.sleep(0.2)
        d.proc.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        d.proc.send_signal(signal.SIGCONT)
        st = _wait(lambda: (s := _status(d)).get("last_result") and s["state"] == "IDLE" and s, what="the end")
        result = st["last_result"]
        assert result["outcome"] == "done", result
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
        _wait(lambda: read_records(result["record"])[1], what="the record")
        seq = [m["seq"] for m in iter_topic(read_records(result["record"])[0], "/setpoints")]
        assert seq == list(range(len(seq))) and len(seq) > 250 * result["computed_s"]
        assert st["loop"]["dropped_samples"] == 0
    finally:
        d.stop()


def test_pickctl_against_a_daemon_that_dies(tmp_path):
    """pickd SIGKILLed while `pickctl execute` waits: one line naming what was last seen, exit 1, no
    traceback; `pickctl status` afterwards: one line, exit 1. The real-time process stops the arm
    and exits (no orphan), the simulated controller too."""
    d = DaemonProcess(tmp_path)
    rt = d.rt_pid()
    execute = subprocess.Popen(
        [str(BIN / "pickctl"), "execute", "--to", "100,-60,60,90,0", "--socket", str(d.socket)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait(lambda: _status(d).get("state") == "MOVING", what="MOVING")
    time.sleep(0.2)
    d.stop(signal.SIGKILL)
    out, err = execute.communicate(timeout=30)
    assert execute.returncode == 1, (out, err)
    (line,) = err.strip().splitlines()
    assert line.startswith("pickctl execute: error: pickd on ") and "last seen: MOVING, segment 1/" in line, line
    assert "Traceback" not in err
    r = d.pickctl("status")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "no pickd is listening" in r.stderr
    _wait(lambda: not _alive(rt), timeout_s=15, what="the real-time process to stop the arm and exit")


def test_a_lost_daemon_is_a_clear_error_for_every_verb(tmp_path):
    sock = tmp_path / "none.sock"
    for verb in (
        ["status"],
        ["stop"],
        ["reset"],
        ["home"],
        ["execute", "p1"],
        ["plan", "--daemon", "--to-fruit", "tomato-1"],
    ):
        r = subprocess.run(
            [str(BIN / "pickctl"), *verb, "--socket", str(sock)], capture_output=True, text=True, timeout=60
        )
        assert r.returncode == 1 and "Traceback" not in r.stderr, (verb, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "no pickd is listening on" in r.stderr, (verb, r.stderr)


def _latest_tick(d: DaemonProcess, steal: StealSampler) -> str:
    """The latest tick in pickd's records, and the hypervisor's steal around it (a stall that
    the host's hypervisor took is no fault of the loop's: the reader should know which it was)."""
    late_us, t_ns = 0.0, 0
    for path in sorted(d.records.glob("*.mcap")):
        for m in iter_topic(read_records(path)[0], "/setpoints"):
            if m["lateness_us"] > late_us:
                late_us, t_ns = m["lateness_us"], m["t_ns"]
    stolen_s, window_s = steal.in_window(t_ns - int(late_us * 1e3), t_ns)
    return (
        f"latest tick {late_us / 1e3:.1f} ms late; the hypervisor's steal on one CPU in that "
        f"{window_s * 1e3:.0f} ms: {stolen_s * 1e3:.0f} ms\n"
    )


@pytest.mark.parametrize("hogs", [2])
def test_picks_with_cpu_hogs_beside_pickd(tmp_path, hogs):
    """The light form of the stress run: pickd with two CPU-bound processes at normal priority
    beside it picks three fruits; every motion done, within 3% of computed where it is one line."""
    with cpu_hogs(hogs, seconds=300), StealSampler() as steal:
        d = DaemonProcess(tmp_path)
        try:
            results = []
            for fruit in ("tomato-2", "tomato-1", "tomato-3"):
                r = d.pickctl("execute", "--to-fruit", fruit, "--json")
                assert r.returncode == 0, _latest_tick(d, steal) + r.stderr + d.log_path.read_text()[-3000:]
                results.append(json.loads(r.stdout))
            st = _status(d)
        finally:
            d.stop()
    assert all(r["outcome"] == "done" and settled(r["final_error_counts"]) for r in results), results
    one_line = [r for r in results if r["segments"] == 1]
    assert one_line and all(abs(r["measured_s"] / r["computed_s"] - 1) <= 0.03 for r in one_line), results
    assert st["state"] == "IDLE" and st["fault"] is None
    assert st["loop"]["dropped_samples"] == 0


def _children(pid: int) -> list[int]:
    out = []
    for stat in os.listdir("/proc"):
        if stat.isdigit():
            try:
                with open(f"/proc/{stat}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == pid:
                out.append(int(stat))
    return out


def _cmdline(pid: int) -> str:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().replace(b"\0", b" ").decode()


def test_a_stalled_simulated_controller_is_no_following_error(tmp_path):
    """The simulated controller frozen for 80 ms mid-motion (as a starved process is): its states
    are that old when it runs again, and each carries the reference it followed, so the following
    error compares like with like; the motion ends done (a stale state against the newest setpoint
    read as an 8 deg error)."""
    d = DaemonProcess(tmp_path)
    try:
        (sim,) = [p for p in _children(d.proc.pid) if "firmware_sim.fieldbus" in _cmdline(p)]
        assert d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait").returncode == 0
        _wait(lambda: _status(d).get("motion", {}).get("elapsed_s", 0) > 0.4, what="the motion at speed")
        os.kill(sim, signal.SIGSTOP)
        time.sleep(0.08)
        os.kill(sim, signal.SIGCONT)
        st = _wait(lambda: (s := _status(d)).get("last_result") and s["state"] != "MOVING" and s, what="the end")
        assert st["last_result"]["outcome"] == "done" and st["state"] == "IDLE", st
    finally:
        d.stop()
