"""A stall of pickd's real-time process within the span never reaches the arm, on the backends whose
controller holds the future (issue #29): the simulated firmware as a real process, pickd's real-time
process SIGSTOPped 150 ms in the middle of a motion. bench/stall.py measures the same for every
duration, 20 times each (docs/benchmarks.md)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.support.processes import DaemonProcess, FirmwareProcess, pickd_on, wait_status
from tests.support.settle import settled

pytestmark = pytest.mark.hil

# A CAN rig (firmware_sim --can-slcan and its master) takes ~1.3 CPUs here: marked `can`, one at a time.
BACKENDS = [pytest.param("canopen", marks=pytest.mark.can), "mk2-stream"]
PROGRAM_CONFIG = '[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{dev}"\nbaud = 9600\nmode = "program"\n'

# A stall from a motion's first ticks: the drive holds what the start's lead put there (the table's
# lead_rows: for a stall of the span from the start, the braking the arm needs when it ends too).
START_STALL_S = 0.15


def _stall_at(d, c, plan, at_s: float, stall_s: float) -> dict:
    """The real-time process SIGSTOPped `stall_s` from `at_s` after the execute reply; the status
    once this motion has ended (a stall from its first ticks may hold back its start's event)."""
    time.sleep(at_s)
    os.kill(d.rt_pid(), signal.SIGSTOP)
    time.sleep(stall_s)
    os.kill(d.rt_pid(), signal.SIGCONT)
    return wait_status(c, lambda s: s.get("last_result", {}).get("plan_id") == plan["plan_id"])


@pytest.mark.parametrize("at", ["mid-motion", "start"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_stall_within_the_span_leaves_the_motion_done_on_its_computed_time(tmp_path, backend, at):
    """`start`: the stall from the motion's first ticks, when the drive holds only what the link put
    there during the start's lead (status loop.start_lead_s: the span's records at the link's rate)."""
    with pickd_on(tmp_path, backend) as (d, c):
        loop = c.call("status")["loop"]
        assert loop["span_s"] == 0.2  # the shipped default
        # the span's alone: 0.095 s on the MK2 stream (three records more: a record's rows come with
        # the next one, and the start's gate must not hold a start without a stall); on CAN the
        # fill's 0.02 and hal.canopen.start_span_s's 0.2 (the drives have no gate)
        low, high = (0.0, 0.1) if backend == "mk2-stream" else (0.2, 0.25)
        assert low < loop["start_lead_s"] <= high, loop
        plan = c.call("execute", to_fruit="tomato-1")
        # mid-motion at speed, or just after the lead (the reply comes as the tick accepts it)
        if at == "mid-motion":
            st = _stall_at(d, c, plan, 0.4 * plan["motion_time_s"], 0.15)
        else:  # this motion's own lead: its start lies ahead of the status's clock until then
            lead_s = max(-c.call("status")["motion"]["elapsed_s"], 0.0)
            st = _stall_at(d, c, plan, lead_s + 0.005, START_STALL_S)
        result = st["last_result"]
        assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
        assert settled(result["final_error_counts"]), result
        # the arm did not pause: the motion took its time, but where the stall hid its arrival;
        # or, on the MK2 stream, a stall that still fell in the lead (the status's elapsed time is
        # its last sample's; once, in the fresh-clone run at 7ced746: 0.935 s for 0.727 s) held
        # the start at the gate, as late as the stall and the lead's refill
        # (test_a_stall_within_the_start_lead_delays_the_start_on_the_mk2_stream)
        held = st["hal"]["link"].get("start_holds", 0)
        late_s = START_STALL_S + loop["start_lead_s"] if held else 0.0
        assert result["measured_s"] <= result["computed_s"] * 1.03 + 0.15 + late_s, (result, held)
        # status shows the drive's buffer; at rest it holds its tail at rest, 0 to 2 records beyond
        # the tick (a fill > 0 was asserted here, and was 0 in 2 runs of ~40: a report between them)
        assert 0 <= st["hal"]["link"]["buffer_fill_s"] <= 2 * 4 / 200 + 1e-9, st["hal"]["link"]


def test_a_stall_within_the_start_lead_delays_the_start_on_the_mk2_stream(tmp_path):
    """The stall from a third of the motion's lead, when the controller holds the motion's first
    records only: started on time it ran dry at low speed (UNDERRUN in 4 of 6 runs before the
    start's gate, mk2spec.row_buffer). Now it waits at rest, the start as late as the stall: done,
    measured within 1% of computed plus the stall and the refill, and status counts the hold."""
    stall_s = 0.2  # the span: the longest stall the acceptance asks to ride through
    with pickd_on(tmp_path, "mk2-stream") as (d, c):
        plan = c.call("execute", to_fruit="tomato-1")
        lead_s = max(-c.call("status")["motion"]["elapsed_s"], 0.0)
        st = _stall_at(d, c, plan, lead_s / 3, stall_s)
        result = st["last_result"]
        assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
        assert settled(result["final_error_counts"]), result
        assert result["measured_s"] <= result["computed_s"] * 1.01 + stall_s + 0.05, result
        link = st["hal"]["link"]
        assert link.get("start_holds", 0) == 1 and link["slip_s"] == 0.0, link  # taken back at rest


@pytest.mark.can
def test_a_stall_while_the_link_fills_the_can_drives_ends_before_the_arm_moves(tmp_path):
    """The stall of the span from the lead's second tick, when the drives hold the motion's first
    records only (1 of 20 such runs of bench.stall was an UNDERRUN before the start waited
    hal.canopen.start_span_s beyond the fill): the drives still hold the arm at rest when it ends,
    and the motion starts on time, done within 1% of computed."""
    stall_s = 0.2  # the span: the longest stall the acceptance asks to ride through
    with pickd_on(tmp_path, "canopen") as (d, c):
        plan = c.call("execute", to_fruit="tomato-1")
        lead_s = -c.call("status")["motion"]["elapsed_s"]
        assert lead_s > stall_s, lead_s  # the status came within the lead
        st = _stall_at(d, c, plan, 0.004, stall_s)
        result = st["last_result"]
        assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
        assert settled(result["final_error_counts"]), result
        assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.01, result


@pytest.mark.parametrize("at_fraction", [0.4, 0.9])
def test_a_stall_on_the_sim_backend_changes_neither_the_motion_nor_its_measured_time(tmp_path, at_fraction):
    """The simulated drive holds the span and stamps its samples: a 150 ms stall mid-motion, or
    over the arrival itself (0.9 of the motion: the tick that sees the arm arrive wakes ~0.1 s
    after it did), leaves the measured time within 1% of computed (issue #29's acceptance; the
    stall hid the arrival before, up to +19%)."""
    d = DaemonProcess(tmp_path)
    try:
        with d.client() as c:
            wait_status(c, lambda s: s["state"] == "IDLE")
            plan = c.call("execute", to_fruit="tomato-1")
            st = _stall_at(d, c, plan, at_fraction * plan["motion_time_s"], 0.15)
            result = st["last_result"]
            assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
            assert settled(result["final_error_counts"]), result
            assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.01, result
    finally:
        d.stop()


def test_a_stall_past_the_dead_loop_limit_ends_in_fault_with_the_arm_at_rest_in_the_record(tmp_path):
    """The simulated controller's own process, pickd's real-time process SIGSTOPped 0.7 s from 0.2 s
    into a 0.7 s motion: a dead loop (FAULT), the controller brakes on its own when its buffer runs
    dry, and the tick that wakes after the motion's end must still read a live state to end the run
    on, so the record ends with the arm at rest (the 1 kHz controller's state pipe once filled in
    0.36 s and dropped the newest states: the host read a 0.35 s old one, took it for a lost link
    and closed the record on the last state before the stall, at speed)."""
    from daemon.runtime.record import iter_topic, read_records

    d = DaemonProcess(tmp_path)
    try:
        with d.client() as c:
            wait_status(c, lambda s: s["state"] == "IDLE")
            plan = c.call("execute", to_fruit="tomato-1")
            time.sleep(0.2)
            os.kill(d.rt_pid(), signal.SIGSTOP)
            time.sleep(max(0.7, plan["motion_time_s"]))
            os.kill(d.rt_pid(), signal.SIGCONT)
            st = wait_status(c, lambda s: s["state"] == "FAULT" and s.get("last_result"))
            assert "has not ticked" in st["fault"], st["fault"]
            # the first tick after the stall read a live state: the link was never taken for lost
            assert st["hal"]["link"]["timeouts"] == 0, st["hal"]["link"]
            time.sleep(0.5)  # the record is closed in the background
    finally:
        d.stop()
    (path,) = sorted(d.records.glob("*.mcap"))
    records, complete = read_records(path)
    assert complete
    states = list(iter_topic(records, "/joint_states"))
    last = states[-1]
    assert max(abs(v) for v in last["velocity_deg_s"]) <= 1.0, last
    fault_ns = next(r.message["t_ns"] for r in records if r.topic == "/events" and r.message.get("event") == "fault")
    assert last["t_ns"] > fault_ns  # a state read after the stall, not the last one before it


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_stall_twice_the_span_is_ridden_through_or_an_underrun_never_a_following_error(tmp_path, backend):
    """400 ms mid-motion: the drive runs the span and the braking rows beyond it, and stops on the
    path only where the rows left are fewer than a stop needs (UNDERRUN). The host's late tick
    after the stall asks for its slot's sample: the drive answers from its encoder history (1 s
    kept; with 256 ms it answered with a position from mid-stall and the host saw a following
    error of 5-11 deg that the arm never had)."""
    with pickd_on(tmp_path, backend) as (d, c):
        plan = c.call("execute", to_fruit="tomato-1")
        st = _stall_at(d, c, plan, 0.35 * plan["motion_time_s"], 0.4)
        if st["state"] == "IDLE":
            assert st["last_result"]["outcome"] == "done", st["last_result"]
        else:
            assert "UNDERRUN" in st["fault"], st["fault"]


def test_a_stall_in_program_mode_is_no_silence_of_the_controller(tmp_path):
    """Program mode at 9600 baud: the controller runs the uploaded motion on its own, so a 400 ms
    stall of the host mid-motion changes nothing the arm does. The host's own poller stood still
    with it: the answers' silence counts from the stall's end (it counted the stall itself, and
    4 of 20 such stalls ended in 'no answer to polls for 0.46 s' with the controller answering)."""
    fw = FirmwareProcess("--pty", "PTY", "--baud", "9600")
    try:
        d = DaemonProcess(tmp_path, config=PROGRAM_CONFIG.format(dev=fw.device))
        try:
            with d.client() as c:
                wait_status(c, lambda s: s["state"] == "IDLE")
                plan = c.call("execute", to_fruit="tomato-1")
                # Once its points are all up (the first motion streams its start: a stall longer
                # than the stream's lead while points still go up is a LATE POINT, beyond what the
                # controller holds; a959aec's CI run stalled it there at half the motion, beside
                # another test's rig), and at half the motion at the earliest.
                t0, deadline = time.monotonic(), time.monotonic() + 5
                while not [e for e in d.log_events() if e.get("event") == "link_uploaded"]:
                    assert time.monotonic() < deadline, d.log_path.read_text()[-2000:]
                    time.sleep(0.01)
                at_s = max(0.0, 0.5 * plan["motion_time_s"] - (time.monotonic() - t0))
                st = _stall_at(d, c, plan, at_s, 0.4)
                result, link = st["last_result"], st["hal"]["link"]
                assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
                # measured by the controller's own stamps: the stall is not in it
                assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
                assert link["host_stalls"] >= 1 and link.get("timeouts", 0) == 0, link
        finally:
            d.stop()
    finally:
        fw.stop()
