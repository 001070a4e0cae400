"""Queue items with the host's ids (numbered lines, docs/mk2-protocol.md "Queue items with ids"):
the simulated controller, in-process on a simulated clock, keeps the id each MOVES and QGRIP gave
its item, names the item it runs by it in every P frame, and reports each id's state and stamps
(MSTAT); a line whose every answer is lost was still taken once, and its MSTAT says so. The host's
side of it (the queue's mirror) on its own."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.core.timing import time_path
from hal.base import HardwareError
from hal.mk2.clock import ControllerClock
from hal.mk2.follow import Frame, ProgramFollower
from hal.mk2.queue_mirror import Program, QueuedGrip, QueueMirror
from mk2spec import protocol as wire
from mk2spec.spline import SplineMotion
from tests.support.simulated_line import SimulatedLine


def _segment(line: SimulatedLine, *deg):
    p = line.ctl.profile
    wp = np.radians(np.array([np.degrees(p.home_rad), *deg], dtype=float))
    return time_path(wp, p.velocity_max_rad_s, p.acceleration_max_rad_s2, 0.2).segments[0]


def _mstat(line: SimulatedLine, item: int) -> wire.ItemReport:
    (reply,) = line.exchange([f"MSTAT {item}"], window=1)
    return wire.parse_mstat(reply[0])


def test_each_item_keeps_the_hosts_id_in_the_poll_and_mstat_tells_its_state():
    line = SimulatedLine()
    seg = _segment(line, [30, -70, 80, 90, 0])
    ms = line.upload("A1", seg, 12)
    replies = line.exchange([f"MOVES A1 1 12 {ms} ID 2A", "QGRIP CLOSE ID 2B", "QGRIP OPEN ID 2C"], window=1)
    assert replies == [["Done."]] * 3
    assert [m.wire_id for m in line.ctl.queue.motions] == [0x2A, 0x2B, 0x2C]
    assert _mstat(line, 0x2B).state == "Q" and _mstat(line, 0x07) == wire.ItemReport(
        0x07, "U", wire.NO_TIME, wire.NO_TIME, wire.NO_TIME
    )
    line.run(seg.duration_s / 2)
    st = line.poll()
    assert st.motion == 0x2A and st.status & wire.ST_MOVING and st.started_ms != wire.NO_TIME
    moving = _mstat(line, 0x2A)
    assert moving.state == "R" and moving.started_ms == st.started_ms and moving.finished_ms == wire.NO_TIME
    line.run(seg.duration_s / 2 + 0.4)  # the settle, then the close (0.25 s) runs
    assert line.poll().motion == 0x2B
    done = _mstat(line, 0x2A)
    assert done.state == "D" and done.final and done.started_ms < done.arrived_ms <= done.finished_ms
    assert line.exchange(["A"], window=1) == [["Done."]]  # the close finishes on its own; the open is dropped
    assert _mstat(line, 0x2C).state == "A" and _mstat(line, 0x2C).final


def test_an_id_that_is_not_two_hex_digits_is_refused_and_queues_nothing():
    line = SimulatedLine()
    with pytest.raises(HardwareError, match=r"'QGRIP CLOSE ID 2G' refused: \*\*\* BAD ID 2G \(2 hex digits\)"):
        line.exchange(["QGRIP CLOSE ID 2G"], window=1)
    assert not line.ctl.queue.motions


def test_a_queued_line_whose_every_answer_is_lost_ran_once_and_its_mstat_says_it_was_taken():
    """The line went up and ran; its answer and those to each copy sent again were lost. The
    exchange gives up (the host cannot tell from it whether the item is queued); the id's MSTAT
    tells, and the controller holds it once."""
    line = SimulatedLine(lambda b: [] if b.startswith(b"#00 ") else [(0.0, b)])
    with pytest.raises(HardwareError, match=r"no whole reply to 'QGRIP CLOSE ID 05'"):
        line.exchange(["QGRIP CLOSE ID 05"], window=1)
    assert line.counts["line_resends"] == 3 and len(line.ctl.queue.motions) == 1
    assert _mstat(line, 0x05).state in ("Q", "R", "D")
    assert _mstat(line, 0x06).state == "U"  # and one never sent is not there


def test_the_mirror_gives_ids_as_lines_go_and_counts_on_over_a_clrbuf():
    mirror = QueueMirror()
    mirror.reset(ids=True)
    program = Program(moves=["MOVES A1 1 12 300", "MOVES A2 1 9 200"])
    _, lines = mirror.moves_going(program, program.moves)
    assert lines == ["MOVES A1 1 12 300 ID 00", "MOVES A2 1 9 200 ID 01"] and program.after_id is None
    assert mirror.next_index == 2  # taken as the lines go, answered or not
    program.motions = [SplineMotion(np.zeros((3, 5)), 0.3), SplineMotion(np.zeros((3, 5)), 0.2)]
    mirror.moves_taken(program, program.moves, 0.0)
    grip = QueuedGrip(close=True)
    assert mirror.grip_going(grip) == 2 and grip.index == 2
    mirror.grip_taken(grip)
    assert mirror.last_id == 2 and mirror.next_index == 3
    mirror.cleared()
    assert mirror.next_index == 3 and mirror.passed == 3 and mirror.last_id is None  # ids count on
    nxt = Program(moves=["MOVES B1 1 5 100"])
    _, (going,) = mirror.moves_going(nxt, nxt.moves)
    assert going.endswith(" ID 03") and nxt.after_id is None and nxt.first_index == 3
    plain = QueueMirror()  # without ids: the controller numbers, from 0 after CLRBUF
    _, lines = plain.moves_going(program, program.moves)
    assert lines == program.moves and plain.next_index == 0


def test_the_mirror_asks_again_for_an_item_mstat_showed_queued_or_running_and_not_for_one_done():
    mirror = QueueMirror()
    mirror.reset(ids=True)
    for _ in range(3):
        mirror.take_id()
    assert mirror.watch(3) and list(mirror.asks) == [0, 1, 2]
    mirror.asks.clear()
    t = wire.NO_TIME
    assert mirror.note_stamps(0, ["MSTAT 00 D 000064 0000C8 00012C"]).final
    assert mirror.note_stamps(1, [f"MSTAT 01 Q {t:06X} {t:06X} {t:06X}"]) is not None  # not dropped: queued
    assert mirror.note_stamps(2, [f"MSTAT 02 U {t:06X} {t:06X} {t:06X}"]).final  # never taken
    assert mirror.note_stamps(2, ["MSTAT 07 D 000001 000002 000003"]) is None  # another item's answer
    assert mirror.watch(3) and list(mirror.asks) == [1]  # queued is asked again, never taken as dropped
    assert mirror.passed == 1
    mirror.asks.clear()
    assert mirror.note_stamps(1, ["Done."]) is None  # an answer with no MSTAT line of it
    assert mirror.watch(3) and list(mirror.asks) == [1]  # asked again, not left asked for ever
    # An exchange that failed before the answer was read (the worker's error path): asked again
    # at the next frame, not left marked asked (the host would never read the item's end).
    mirror.asks.clear()
    assert not mirror.watch(3)  # asked, unanswered: not asked twice meanwhile
    mirror.unasked([1])
    assert mirror.watch(3) and list(mirror.asks) == [1]


def test_with_ids_a_frame_naming_the_programs_item_is_followed_before_its_moves_answer_came():
    """The MOVES' answer was lost and is sent again while the arm already runs it: the frame
    names the program's item by its id, so its reference is the motion's, not its start."""
    clock = ControllerClock()
    clock.observe(0, 10.0, 0.0)
    mirror = QueueMirror()
    mirror.reset(ids=True)
    mirror.cleared_t = 9.0
    follower = ProgramFollower(mirror, clock)
    points = np.linspace(0.0, 1.0, 5)[:, None] * np.ones((1, 5))
    program = Program(motions=[SplineMotion(points, 1.0)], moves=["MOVES A1 1 5 1000"])
    mirror.moves_going(program, program.moves)  # its answer not in: live_after_s is None
    ps = wire.ProgramState(0, 1_500, 1_000, wire.NO_TIME, (0,) * 5, wire.ST_SERVO_ON | wire.ST_MOVING, 0)
    out = follower.follow(program, Frame(ps, 11.5, 1.5, 0), 0.0)
    np.testing.assert_allclose(out.reference_rad, program.motions[0].sample(0.5)[0])
    assert out.progress.started_ns == int(11.0 * 1e9) and not out.progress.uploading
    plain = QueueMirror()  # without ids the frame is not known to be its until the answer
    out = ProgramFollower(plain, clock).follow(
        Program(motions=program.motions, first_index=0), Frame(ps, 11.5, 1.5, 0), 0.0
    )
    assert out.reference_rad is None and out.progress.uploading
