"""The MK2 program driver's parts, each on its own, without a pty or a thread: the controller's
clock, the queue's mirror, the follower of a state frame, the upload's plan, the vector banks,
the line's measured rate."""

from __future__ import annotations

import time
from collections import Counter, deque

import numpy as np
import pytest

from daemon.core.timing import time_path
from hal.base import HardwareError
from hal.mk2.banks import STAGE_BANKS, VectorBanks
from hal.mk2.clock import ControllerClock, FrameVelocity, stamp_s
from hal.mk2.follow import Frame, ProgramFollower
from hal.mk2.line_rate import SAMPLE_LINES, UNMEASURED_FACTOR, LineRate
from hal.mk2.liveness import ControllerLiveness
from hal.mk2.queue_mirror import Program, QueuedGrip, QueueMirror
from hal.mk2.upload import VECTOR_POINTS, PointSettings, plan_upload
from mk2spec import protocol as wire
from mk2spec.spline import SplineMotion

AT_GOAL = wire.ST_SERVO_ON | wire.ST_HOMED | wire.ST_IN_POSITION


def test_the_controller_clock_unwraps_its_24_bits_and_keeps_the_least_delayed_offset():
    clock = ControllerClock()
    frame_s = 0.05
    assert clock.observe(wire.MS_WRAP - 10, 100.0, frame_s) == pytest.approx((wire.MS_WRAP - 10) / 1000, abs=1e-9)
    first_offset = clock.offset_s
    after_wrap = clock.observe(5, 100.02, frame_s)  # 15 ms later on the controller's clock, wrapped
    assert after_wrap == pytest.approx((wire.MS_WRAP + 5) / 1000, abs=1e-9)
    # it came 20 ms after the first: 5 ms more on its way, so the first frame's offset stays
    assert clock.offset_s == first_offset
    clock.observe(20, 100.025, frame_s)  # 15 ms after the last on the controller's clock, 5 ms on the host's
    assert clock.offset_s == pytest.approx(first_offset - 0.005, abs=1e-9)  # the least delayed so far
    assert abs(clock.to_ns(after_wrap) - (after_wrap + first_offset - 0.005) * 1e9) <= 2  # ns: float rounding
    assert stamp_s(after_wrap, 5, wire.MS_WRAP - 10) == pytest.approx(
        after_wrap - 0.015, abs=1e-9
    )  # a stamp before the wrap
    clock.reset()
    assert clock.observe(5, 0.0, frame_s) == pytest.approx(0.005)  # a new controller: no wraps carried


def test_the_frames_velocity_keeps_its_last_value_while_the_clock_stands_still():
    v = FrameVelocity(2)
    assert np.all(v.update(1.0, np.array([0.0, 0.0])) == 0)
    np.testing.assert_allclose(v.update(1.1, np.array([0.1, -0.2])), [1.0, -2.0])
    np.testing.assert_allclose(v.update(1.1, np.array([0.3, 0.3])), [1.0, -2.0])  # the same clock


def test_the_mirror_numbers_a_poll_near_the_queue_and_asks_each_passed_item_once():
    mirror = QueueMirror()
    program = Program(first_index=250)
    assert mirror.full_index(252 % 256, program) == 252
    assert mirror.full_index(3, program) == 259  # past 255: the poll's kk wrapped
    assert mirror.full_index(249, program) == 249
    assert mirror.watch(3) is True and list(mirror.asks) == [0, 1, 2]
    assert mirror.watch(3) is False  # asked already
    mirror.note_stamps(0, ["MSTAT 00 000064 0000C8 00012C"])
    mirror.note_stamps(1, [f"MSTAT 01 {wire.NO_TIME:06X} {wire.NO_TIME:06X} {wire.NO_TIME:06X}"])  # dropped
    mirror.watch(3)
    assert mirror.passed == 2 and mirror.stamps[0] == (100, 200, 300)
    mirror.cleared()
    assert mirror.next_index == 0 and mirror.passed == 0 and not mirror.stamps and not mirror.asks


def test_an_item_refused_drops_everything_queued_behind_it_and_its_followers_go_out_in_order():
    mirror, urgent = QueueMirror(), deque()
    first, grip, second = Program(), QueuedGrip(close=True), Program(bank="B")
    mirror.chain.update(first=first, second=second)
    mirror.qgrips.append(grip)
    sent = []
    mirror.after_tail(first, lambda: sent.append("first"), urgent)
    mirror.after_tail(grip, lambda: sent.append("grip"), urgent)  # behind the first, not yet out
    assert len(urgent) == 1 and first.then
    urgent.popleft()()
    mirror.item_sent(first, urgent, ok=False)  # refused: nothing behind it may run
    assert grip.aborted and second.aborted and first.sent
    while urgent:
        urgent.popleft()()
    assert sent == ["first", "grip"]  # the grip's send runs, and finds itself aborted (the driver's check)


def _frame(ps: wire.ProgramState, received_s: float = 1.0) -> Frame:
    return Frame(ps, received_s, ps.clock_ms / 1000.0, ps.motion)


def test_a_program_is_finished_only_with_the_controllers_arrival_stamp():
    """A poll can catch the in-position bit a controller step before the motion's arrival stamp
    (the soak found a motion ended with no measured time so): finished waits for the stamp."""
    clock = ControllerClock()
    clock.observe(0, 0.0, 0.0)
    follower = ProgramFollower(QueueMirror(), clock)
    program = Program(motions=[SplineMotion(np.zeros((5, 5)), 1.0)], live_after_s=0.0, started_ns=1, first_index=0)
    started_ms, clock_ms = 1_000, 2_500  # 1.5 s into a 1 s motion
    for arrived_ms, finished in ((wire.NO_TIME, False), (2_400, True)):
        ps = wire.ProgramState(0, clock_ms, started_ms, arrived_ms, (0,) * 5, AT_GOAL, 0)
        assert follower.follow(program, _frame(ps), 0.0).progress.finished is finished
    moving = wire.ProgramState(0, clock_ms, started_ms, 2_400, (0,) * 5, AT_GOAL | wire.ST_MOVING, 0)
    assert not follower.follow(program, _frame(moving), 0.0).progress.finished
    # Faulted (the host watchdog): the protective stop stays latched until the reset; at rest is
    # the end of it, arrival or not.
    latched = wire.ST_SERVO_ON | wire.ST_PROTECTIVE_STOP | wire.ST_FAULT
    for status, finished in ((latched | wire.ST_MOVING, False), (latched, True)):
        ps = wire.ProgramState(0, 1_700, started_ms, wire.NO_TIME, (0,) * 5, status, 1)
        assert follower.follow(program, _frame(ps), 0.0).progress.finished is finished


def test_the_follower_reports_the_reference_at_the_frames_instant_and_the_stamps_on_the_daemons_clock():
    clock = ControllerClock()
    clock.observe(0, 10.0, 0.0)  # host 10 s = controller 0
    follower = ProgramFollower(QueueMirror(), clock)
    points = np.linspace(0.0, 1.0, 5)[:, None] * np.ones((1, 5))
    program = Program(motions=[SplineMotion(points, 1.0)], live_after_s=0.5, first_index=0)
    ps = wire.ProgramState(0, 1_500, 1_000, wire.NO_TIME, (0,) * 5, wire.ST_SERVO_ON | wire.ST_MOVING, 0)
    out = follower.follow(program, _frame(ps, received_s=11.5), 0.0)
    np.testing.assert_allclose(out.reference_rad, program.motions[0].sample(0.5)[0])
    assert program.started_ns == int(11.0 * 1e9) and out.progress.started_ns == program.started_ns
    assert not out.progress.finished and not out.idle and out.progress.arrived_ns is None


def test_a_queued_gripper_action_holds_the_reference_at_the_end_of_the_motion_before_it():
    """The host still follows the transfer (its end not yet seen: its MSTAT answers lost) while the
    controller runs the queued approach, then the queued close: the reference is the approach's
    at the frame's instant, then the approach's end, never the transfer's goal (the noisy cycles'
    following error of 17.5 deg). A queued motion not yet started holds the one before it."""
    clock = ControllerClock()
    clock.observe(0, 0.0, 0.0)
    mirror = QueueMirror()
    follower = ProgramFollower(mirror, clock)

    def line(a_deg, b_deg):
        return np.radians(np.linspace(a_deg, b_deg, 5))[:, None] * np.ones((1, 5))

    transfer = Program(motions=[SplineMotion(line(0, 10), 1.0)], live_after_s=0.0, first_index=0)
    transfer.started_ns = 1
    approach = Program(motions=[SplineMotion(line(10, 20), 1.0), SplineMotion(line(20, 30), 1.0)], first_index=1)
    mirror.chain["approach"] = approach  # items 1, 2; the close is item 3
    moving = wire.ST_SERVO_ON | wire.ST_MOVING
    for item, started_ms, clock_ms, want_deg in (
        (1, 2_000, 2_500, 15.0),  # the approach's first motion, half-way
        (2, wire.NO_TIME, 3_100, 20.0),  # its second not yet started: the first one's end
        (3, 5_200, 5_300, 30.0),  # the close: the approach's end
    ):
        ps = wire.ProgramState(item, clock_ms, started_ms, wire.NO_TIME, (0,) * 5, moving, 0)
        out = follower.follow(transfer, _frame(ps), 0.0)
        np.testing.assert_allclose(np.degrees(out.reference_rad), want_deg, atol=1e-6, err_msg=str(item))


def test_the_upload_skips_a_preset_point_and_defines_only_the_vectors_the_controller_lacks(profile):
    home = profile.home_rad
    traj = time_path(
        np.stack([home, home + np.radians([20, 0, 0, 0, 0]), home + np.radians([20, 15, 0, 0, 0])]),
        profile.velocity_max_rad_s,
        profile.acceleration_max_rad_s2,
        0.2,
    )
    settings = PointSettings(0.04, 0.12, np.radians(0.05))
    fresh, defined = plan_upload(traj, "B", profile, settings, {}, {})
    assert [s.vector for s in fresh] == ["B1", "B2"] and all(s.dimp is not None for s in fresh)
    assert defined == [("B1", max(VECTOR_POINTS, fresh[0].points)), ("B2", max(VECTOR_POINTS, fresh[1].points))]
    rest = tuple(int(c) for c in np.rint(home / profile.rad_per_count))
    again, defined = plan_upload(traj, "B", profile, settings, dict(defined), {"B1": rest})
    assert defined == [] and all(s.dimp is None for s in again)
    assert again[0].preset == 1 and len(again[0].setpv) == fresh[0].points - 1  # point 1 is there
    assert again[1].preset == 0
    assert again[0].moves() == f"MOVES B1 1 {fresh[0].points} {again[0].duration_ms}"
    assert again[0].duration_ms >= traj.segments[0].duration_s * 1000 > again[0].duration_ms - 1


def test_a_bank_is_taken_from_the_free_ones_and_with_none_free_the_oldest_staged_motion_gives_its_up():
    banks = VectorBanks()
    running = Program(bank="A")
    assert banks.take([running]) == "B"
    for key, bank in zip("123456", "BCDEFG", strict=True):
        banks.staged[key] = Program(bank=bank)
    queued = Program(bank="H")
    oldest = banks.staged["1"]
    assert banks.free([running, queued]) == []
    assert banks.take([running, queued]) == "B" and oldest.aborted and "1" not in banks.staged
    # a run of the third staged motion drops the one staged before it, keeps those after
    second, third = banks.staged["2"], banks.staged["3"]
    assert banks.take_staged("3") is third and second.aborted and list(banks.staged) == ["4", "5", "6"]
    assert banks.take_staged("nothing staged") is None and banks.take_staged(None) is None
    every = [Program(bank=b) for b in STAGE_BANKS]
    banks.staged.clear()
    with pytest.raises(HardwareError, match=r"every bank of vectors \(ABCDEFGH\) holds a motion queued to run"):
        banks.take(every)


@pytest.mark.parametrize(
    "how, defined_again",
    [("ran", False), ("aborted", True), ("failed", True), ("never ran", True)],
)
def test_a_bank_whose_last_program_never_ran_is_defined_again(how, defined_again):
    """VectorBanks.usable: the bank's vectors as they are, but not those its last program filled
    and never ran (dropped, its upload failed, its MOVES never taken): a streamed MOVES there would
    take their points (tests/test_mk2_streamed_start.py)."""
    banks = VectorBanks()
    banks.points.update({"C1": 48, "C2": 48, "D1": 48})
    prev = Program(bank="C", motions=[SplineMotion(np.zeros((4, 5)), 1.0)] * 2)
    assert banks.usable(prev) == {"C1": 48, "C2": 48, "D1": 48}  # the first to use it
    prev.live_after_s = None if how == "never ran" else 1.0
    prev.aborted, prev.error = how == "aborted", "mk2: no whole reply" if how == "failed" else None
    later = Program(bank="C")
    assert banks.usable(later) == ({"D1": 48} if defined_again else {"C1": 48, "C2": 48, "D1": 48})
    assert banks.usable(later) == {"C1": 48, "C2": 48, "D1": 48}  # its own upload again: as they are


def test_a_vector_defined_again_loses_its_preset_point_and_a_new_controller_forgets_them_all():
    banks = VectorBanks()
    banks.defined("A1", 40)
    banks.preset["A1"] = (1, 2, 3, 4, 5)
    banks.defined("A1", 40)
    assert banks.points == {"A1": 40} and "A1" not in banks.preset
    banks.preset["A1"] = (1, 2, 3, 4, 5)
    banks.staged["k"] = Program(bank="B")
    banks.forget()
    assert not banks.points and not banks.preset and not banks.staged


def test_the_lines_rate_is_the_worst_of_the_last_whole_uploads_and_never_above_the_baud_rate():
    rate = LineRate(9600)
    assert not rate.measured and rate.factor == UNMEASURED_FACTOR
    line_bytes = [40] * SAMPLE_LINES
    wire_s = 10.0 * 40 / 9600  # one 40-byte line at 9600 baud: 41.7 ms
    rate.note(line_bytes, [i * wire_s * 1.2 for i in range(SAMPLE_LINES)])
    assert rate.measured and rate.factor == pytest.approx(1.2)
    rate.note(line_bytes[:-1], [i * wire_s * 3 for i in range(SAMPLE_LINES - 1)])  # too few lines: not measured
    rate.note(line_bytes, [i * wire_s * 2 for i in range(SAMPLE_LINES - 1)])  # one line unanswered: not either
    assert rate.factor == pytest.approx(1.2)
    rate.note(line_bytes, [i * wire_s * 1.5 for i in range(SAMPLE_LINES)])
    assert rate.factor == pytest.approx(1.5)
    for _ in range(5):  # the 1.5 upload is no longer one of the last five
        rate.note(line_bytes, [i * wire_s * 0.8 for i in range(SAMPLE_LINES)])
    assert rate.factor == 1.0  # replies read in one chunk: closer than the line can carry, taken as 1


def test_a_streamed_start_leads_by_one_resend_more_on_a_line_that_faltered_lately(monkeypatch):
    """hal.mk2.uploader: the lead of a streamed start's points is the setting on a clean line; on
    one that refused or lost a line within FALTER_MEMORY_S, one resend more (its reply timeout and
    the window again at the line's rate), and the setting again once the line has been clean."""
    from collections import Counter
    from types import SimpleNamespace

    from hal.mk2 import uploader as up

    clock = [1000.0]
    monkeypatch.setattr(up.time, "monotonic", lambda: clock[0])
    hw = SimpleNamespace(counts=Counter(), stream_lead_s=0.2, reply_timeout_s=0.1, line_factor=1.25, baud=9600)
    u = up.ProgramUploader(hw)
    assert u.stream_lead_s(40) == 0.2
    hw.counts["line_resends"] += 1  # the noise cost a line
    clock[0] += 1.0
    resend_s = 0.1 + up.UPLOAD_WINDOW * 10.0 * 1.25 * 40 / 9600
    assert u.stream_lead_s(40) == pytest.approx(0.2 + resend_s)  # 0.51 s
    clock[0] += up.FALTER_MEMORY_S + 1.0
    assert u.stream_lead_s(40) == 0.2


# --- liveness: a lost link, or a line that garbles every report --------------------------------
def _read_every_tick(lv: ControllerLiveness, t0: float, t1: float, heard_every_s: float | None, counts: Counter):
    """The tick's reads every 4 ms from t0 to t1, a line heard (no readable state) every
    heard_every_s: the first HardwareError, or None."""
    n, next_heard = int(round((t1 - t0) / 0.004)), t0
    for k in range(1, n + 1):
        t = t0 + 0.004 * k
        if heard_every_s is not None and t >= next_heard + heard_every_s:
            next_heard = t
            lv.heard(t)
        try:
            lv.check(t, counts)
        except HardwareError as exc:
            return t - t0, exc
    return None


def test_garbled_reports_keep_the_link_alive_but_not_past_the_unread_limit():
    lv = ControllerLiveness(reply_timeout_s=0.1, poll_hz=7.0, frame_s=0.07, reports=True)
    assert lv.silent_s == pytest.approx(0.1 + 3 / 7 + 0.07) and lv.unread_s == pytest.approx(0.1 + 6 / 7 + 0.07)
    t0, counts = time.monotonic(), Counter()
    lv.read_state(t0)
    at_s, exc = _read_every_tick(lv, t0, t0 + 2.0, 1 / 7, counts)  # a garbled report every period
    assert at_s == pytest.approx(lv.unread_s, abs=0.005) and counts["timeouts"] == 1
    assert str(exc) == (
        f"mk2: no readable state for {at_s:.3f} s (limit 1.027 s); the controller speaks, the line garbles its reports"
    )


def test_nothing_from_the_controller_past_the_silent_limit_is_a_lost_link():
    lv = ControllerLiveness(reply_timeout_s=0.1, poll_hz=7.0, frame_s=0.07, reports=True)
    t0 = time.monotonic()
    lv.read_state(t0)
    at_s, exc = _read_every_tick(lv, t0, t0 + 2.0, None, Counter())
    assert at_s == pytest.approx(0.1 + 3 / 7 + 0.07, abs=0.005)  # three reports lost in a row ride through
    assert str(exc) == f"mk2: no answer to polls for {at_s:.3f} s (timeout 0.599 s)"


def test_polled_without_reports_no_state_is_owed_while_the_replies_come():
    """No reports: an upload's replies show the link lives while no poll goes out between them."""
    lv = ControllerLiveness(reply_timeout_s=0.1, poll_hz=7.0, frame_s=0.07, reports=False)
    t0 = time.monotonic()
    lv.read_state(t0)
    assert lv.unread_s is None and _read_every_tick(lv, t0, t0 + 3.0, 0.2, Counter()) is None


def test_time_this_process_stood_still_is_no_silence_of_the_controller():
    lv = ControllerLiveness(reply_timeout_s=0.1, poll_hz=7.0, frame_s=0.07, reports=True)
    t0, counts = time.monotonic(), Counter()
    lv.read_state(t0)
    lv.check(t0 + 0.004, counts)
    lv.check(t0 + 0.9, counts)  # the tick stood still 0.9 s: the silence counts from its end
    assert counts["host_stalls"] == 1 and counts["timeouts"] == 0
    at_s, _ = _read_every_tick(lv, t0 + 0.9, t0 + 3.0, None, counts)
    assert at_s == pytest.approx(lv.silent_s, abs=0.005)
