"""Numbered lines (mk2spec.tagged, issue #30): the driver's exchange (hal.mk2.tagged_exchange) against
the simulated controller, in-process on a simulated clock, through a line that loses, repeats,
delays and garbles the controller's reply lines. Each case ends with the host's view equal to the
controller's: every command applied once, no reply paired with another line."""

from __future__ import annotations

import pytest

from firmware_sim.controller import FIRMWARE_VERSION
from hal.base import HardwareError
from hal.mk2.ordered_exchange import exchange_ordered
from mk2spec import protocol as wire
from mk2spec import tagged
from tests.support.simulated_line import SimulatedLine


def _fate_of(match: bytes, fate):
    """A downlink that gives the first reply line containing `match` the `fate` (a list of
    (delay_s, bytes)), and delivers every other line at once."""
    state = {"done": False}

    def downlink(line: bytes):
        if not state["done"] and match in line:
            state["done"] = True
            return fate(line)
        return [(0.0, line)]

    return downlink


def _queued_grips(line: SimulatedLine) -> int:
    """Items the controller's queue has numbered since its last CLRBUF."""
    return line.ctl.queue.next_index


def test_numbered_lines_are_answered_by_number_with_a_count_in_each_prompt():
    """And `Done.` alone in one line with its prompt: 10 bytes, as on protocol 1."""
    line = SimulatedLine()
    line.ctl.receive(tagged.tag_line(7, "LISTPV POSITION"), line.t)
    out = line.ctl.take_output(line.t).split(b"\r\n")
    assert out[0].startswith(b"#07 1:") and out[1].startswith(b"#07 >1*") and out[2] == b""
    line.ctl.receive(tagged.tag_line(8, "DIMP A1 4"), line.t)
    assert line.ctl.take_output(line.t) == b"#08 .*" + wire.checksum(b"#08 .").encode() + b"\r\n"
    line = SimulatedLine()
    replies = line.exchange(["DIMP A1 4", "LISTPV POSITION", "VER"])
    assert replies[0] == ["Done."] and replies[1][0].startswith("1:") and replies[2] == [FIRMWARE_VERSION]
    assert [s[:4] for s in line.sent] == [b"#00 ", b"#01 ", b"#02 "]
    assert line.counts["replies_discarded"] == 0 and line.ctl.replies.replays == 0


def test_an_untagged_command_is_refused_once_the_numbering_is_on_and_never_executed():
    line = SimulatedLine()
    line.ctl.receive(wire.with_checksum("QGRIP CLOSE"), line.t)
    out = line.ctl.take_output(line.t)
    assert b"*** SEQUENCE REQUIRED" in out and _queued_grips(line) == 0
    assert line.ctl.counters.untagged_refused == 1


def test_a_garbled_untagged_line_is_refused_for_its_checksum_not_its_number():
    """The checksum is read first: a host's `LINES 1` garbled on the way is line noise (sent again),
    not a line without its number (which a restarted host takes for a controller without LINES)."""
    line = SimulatedLine()
    good = wire.with_checksum("LINES 1")
    line.ctl.receive(good[:1] + bytes([good[1] ^ 0x01]) + good[2:], line.t)
    assert b"*** BAD CHECKSUM" in line.ctl.take_output(line.t) and line.ctl.line_version == 2
    line.ctl.receive(good, line.t)
    assert b"Done." in line.ctl.take_output(line.t) and line.ctl.line_version == 1


def test_a_lost_prompt_sends_the_line_again_and_the_controller_answers_from_its_log_not_twice():
    """QGRIP queues an item each time it runs: a line applied twice would queue two."""
    line = SimulatedLine(_fate_of(b"#00 .", lambda b: []))  # its answer (Done. and prompt in one line): lost
    replies = line.exchange(["QGRIP CLOSE"])
    assert replies == [["Done."]]
    assert _queued_grips(line) == 1  # applied once
    assert line.ctl.replies.replays == 1 and line.counts["line_resends"] == 1
    assert line.sent[0] == line.sent[1]  # the same number, the same line


def test_a_duplicated_reply_is_discarded_not_paired_with_the_next_line():
    line = SimulatedLine(_fate_of(b"#00 .", lambda b: [(0.0, b), (0.0, b)]))
    replies = line.exchange(["QGRIP CLOSE", "QGRIP OPEN"], window=1)
    assert replies == [["Done."], ["Done."]]
    assert line.counts["replies_discarded"] == 1 and _queued_grips(line) == 2


def test_a_reply_delayed_past_the_next_command_never_pairs_with_it():
    """Line 0's answer comes 0.3 s late: after its resend was answered, while line 1 (whose own
    answer takes 0.25 s) awaits its reply. Discarded by number; unnumbered, it would have been line
    1's reply."""
    late = {"first": True}

    def downlink(b: bytes):
        if b.startswith(b"#00 .") and late["first"]:
            late["first"] = False
            return [(0.3, b)]
        return [(0.25 if b.startswith(b"#01 ") else 0.0, b)]

    line = SimulatedLine(downlink)
    line.exchange(["QGRIP CLOSE"], window=1)
    replies = line.exchange(["MSTAT 0"], window=1, timeout_s=0.5)
    assert replies[0][0].startswith("MSTAT 00"), replies
    assert line.counts["replies_discarded"] == 1 and _queued_grips(line) == 1


def test_a_garbled_reply_line_makes_its_answer_incomplete_and_the_line_goes_again():
    def flip(b: bytes):
        return [(0.0, b[:5] + bytes([b[5] ^ 0x01]) + b[6:])]

    line = SimulatedLine(_fate_of(b"MSTAT 00", flip))
    line.exchange(["QGRIP CLOSE"], window=1)
    replies = line.exchange(["MSTAT 0"], window=1)
    assert replies[0][0].startswith("MSTAT 00") and len(replies[0]) == 1
    assert line.counts["replies_incomplete"] == 1 and line.ctl.replies.replays == 1


def test_a_line_garbled_on_the_way_up_is_refused_by_number_and_runs_when_sent_again():
    line = SimulatedLine()
    bad = bytearray(tagged.tag_line(0, "QGRIP CLOSE"))
    bad[6] ^= 0x01
    line.ctl.receive(bytes(bad), line.t)
    out = line.ctl.take_output(line.t)
    assert out.startswith(b"#00 *** BAD CHECKSUM") and _queued_grips(line) == 0
    assert line.ctl.replies.replay(0, b"QGRIP CLOSE") is None  # never remembered: sent again, it runs
    line = SimulatedLine(uplink=_garble_copies({1}))  # the exchange: its first copy garbled
    assert line.exchange(["QGRIP CLOSE"], window=1) == [["Done."]]
    assert _queued_grips(line) == 1 and line.counts["checksum_retries"] == 1
    assert [s[:4] for s in line.sent] == [b"#00 ", b"#00 "]  # the same number again


def _garble_copies(which: set[int]):
    """An uplink that flips a byte of the body in the host's copies numbered `which` (from 1)."""
    sent = {"n": 0}

    def uplink(data: bytes) -> bytes:
        sent["n"] += 1
        return data[:6] + bytes([data[6] ^ 0x01]) + data[7:] if sent["n"] in which else data

    return uplink


def test_a_copy_sent_again_and_refused_for_its_checksum_is_not_run_twice():
    """The first copy ran and its answer was lost; the copy sent again was garbled on the way up
    (BAD CHECKSUM: that copy did not run). Sent once more with the same number, it is answered
    from the log: one item queued. With a new number it ran twice (the program soak under noise:
    a streamed motion's point refused IN USE BY A RUNNING MOTION)."""
    line = SimulatedLine(_fate_of(b"#00 .", lambda b: []), uplink=_garble_copies({2}))
    assert line.exchange(["QGRIP CLOSE"], window=1) == [["Done."]]
    assert _queued_grips(line) == 1 and line.ctl.replies.replays == 1
    assert line.counts["checksum_retries"] == 1 and line.counts["line_resends"] == 1
    assert [s[:4] for s in line.sent] == [b"#00 "] * 3


def test_a_controller_that_never_answers_is_an_error_naming_the_line():
    line = SimulatedLine(lambda b: [])
    with pytest.raises(HardwareError, match=r"no whole reply to 'VER' \(no reply within 0.1 s, 3 times\)"):
        line.exchange(["VER"], window=1)
    assert line.counts["line_resends"] == 3


def test_the_reply_log_forgets_numbers_older_than_its_window():
    line = SimulatedLine()
    for _ in range(tagged.REPLAY_WINDOW + 2):
        line.exchange(["VER"], window=1)
    assert line.ctl.replies.replay(0, b"VER") is None  # number 0 is a new line now
    newest = (line._number) & 0xFF
    assert line.ctl.replies.replay(newest, b"VER") is not None


def test_a_version_reply_names_the_line_versions():
    assert tagged.line_versions_of("MK2 controller, firmware_sim 1.1 (pickd) lines 1 2") == (1, 2)
    assert tagged.line_versions_of("MK2 controller, firmware_sim 1.0 (pickd)") == (1,)


def test_unnumbered_lines_pair_by_order_and_a_line_refused_for_its_checksum_goes_again():
    """Line version 1 (hal.mk2.ordered_exchange, the handshake's and old controllers'): each reply
    pairs with the line sent in its place; the first copy of STAT, its checksum broken on the way
    up, was refused and never executed, so it went again and its reply is STAT's."""
    broken = {"first": True}

    def uplink(data: bytes) -> bytes:
        if data.startswith(b"STAT") and broken.pop("first", False):
            return data.replace(b"STAT", b"STAU", 1)  # a bit flipped: its checksum no longer matches
        return data

    line = SimulatedLine(uplink=uplink, numbered=False)
    replies = exchange_ordered(line, ["VER", "STAT", "VER"], window=1, timeout_s=0.2)
    assert replies[0] == replies[2] and "MK2" in replies[0][0]
    assert replies[1] and replies[1] != replies[0]
    assert line.counts["checksum_retries"] == 1 and sum(d.startswith(b"STAT") for d in line.sent) == 2


def _lost_times(prefix: bytes, times: int):
    """A downlink that loses the first `times` reply lines starting with `prefix`."""
    lost = [0]

    def downlink(line: bytes):
        if line.startswith(prefix) and lost[0] < times:
            lost[0] += 1
            return []
        return [(0.0, line)]

    return downlink


def test_a_line_uploaded_beside_the_moving_arm_goes_again_until_the_commands_timeout():
    """hal.mk2.uploader.beside_timeout_s: on numbered lines, with the controller reporting on its
    own, a line uploaded beside the moving arm has the command's whole timeout (2 s), sent again
    every reply time: its answer lost 5 times in a row, the 6th sending is answered, the line run
    once. Given up after 3 resends within a line and a reply (0.15 s), as unnumbered lines still
    are, it was a fault of the motion: 3 of 30 noisy cycles (bench.noisy_cycles, seed 1)."""
    from types import SimpleNamespace

    from hal.mk2.uploader import ProgramUploader

    line_s = 0.05
    numbered = ProgramUploader(SimpleNamespace(reports=True, line_version=2, reply_timeout_s=0.1))
    assert numbered.beside_timeout_s(line_s) is None  # the exchange's default: the command timeout
    line = SimulatedLine(_lost_times(b"#00 ", 5))
    line.reply_timeout_s = 0.1
    assert line.exchange(["QGRIP CLOSE"], timeout_s=2.0) == [["Done."]]
    assert _queued_grips(line) == 1 and line.counts["line_resends"] == 5
    unnumbered = ProgramUploader(SimpleNamespace(reports=True, line_version=1, reply_timeout_s=0.1))
    short_s = unnumbered.beside_timeout_s(line_s)
    assert short_s == pytest.approx(0.15)
    line = SimulatedLine(_lost_times(b"#00 ", 5))
    line.reply_timeout_s = 0.1
    with pytest.raises(HardwareError, match=r"no whole reply to 'QGRIP CLOSE' \(no reply within 0.1 s, 3 times\)"):
        line.exchange(["QGRIP CLOSE"], timeout_s=short_s)
