"""Fuzzing (issue #16): 10^4 random and mutated control-API requests against a real pickd on its
Unix socket, and 10^4 random and mutated serial lines each way (into the host's parser and into
the simulated controller). Seeded: a failure reproduces. No crash, no hang, every reply
well-formed, and nothing that moves the arm without a valid request."""

from __future__ import annotations

import json
import random
import socket
import time

import numpy as np
import pytest

from firmware_sim.controller import Mk2Controller
from mk2spec import protocol as wire
from mk2spec.robot import default_profile
from tests.support.fuzzing import hostile_request, mutate, request_id
from tests.support.processes import DaemonProcess

pytestmark = pytest.mark.hil

ERROR_CODES = {
    "malformed",
    "bad_request",
    "unknown_op",
    "bad_input",
    "invalid_goal",
    "unreachable",
    "no_path",
    "unknown_plan",
    "stale_plan",
    "busy",
    "fault",
    "not_at_rest",
    "not_ready",
    "timeout",
    "reset_refused",
    "planner_failed",
    "nothing_to_do",
    "forbidden",
    "too_large",
}


@pytest.mark.long
def test_ten_thousand_hostile_requests_get_well_formed_replies_and_pickd_keeps_serving(tmp_path):
    rng = random.Random(16)
    d = DaemonProcess(tmp_path)
    codes: dict[str, int] = {}
    try:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(str(d.socket))
        sock.settimeout(30)
        reader = sock.makefile("rb")
        started = time.monotonic()
        for n in range(10_000):
            line = hostile_request(rng, n)
            sock.sendall(line)
            reply_line = reader.readline()
            assert reply_line.endswith(b"\n"), (line, reply_line)
            reply = json.loads(reply_line)
            assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool), reply
            assert reply.get("id") == request_id(line) or reply["ok"] is False, (line, reply)
            if not reply["ok"]:
                err = reply["error"]
                assert err["code"] in ERROR_CODES and isinstance(err["message"], str) and err["message"], (line, reply)
                codes[err["code"]] = codes.get(err["code"], 0) + 1
        elapsed = time.monotonic() - started
        # Beyond the limit: a 1 MiB + line is refused and the connection closed; a new one is served.
        sock.sendall(b"{" + b" " * (1 << 20) + b"}\n")
        assert json.loads(reader.readline())["error"]["code"] == "too_large"
        sock.close()
        with d.client() as c:
            st = c.call("status")
            # a fuzzed stop may have caught a fuzzed motion: the arm can still be decelerating
            assert st["state"] in ("IDLE", "MOVING", "PLANNING", "STOPPING", "FAULT")
            events = d.log_events()
        assert not [e for e in events if e.get("event") == "request_failed" or e.get("code") == "internal"], codes
        assert codes.get("malformed", 0) > 300 and codes.get("bad_input", 0) > 1000, codes
        assert elapsed < 300, elapsed
    finally:
        d.stop()
    assert d.proc.returncode == 0


def _controller_corpus(rng: random.Random) -> list[bytes]:
    counts = tuple(rng.randrange(-500000, 500000) for _ in range(5))
    return [
        wire.StateFrame(rng.randrange(256), counts, rng.randrange(256), rng.randrange(6), rng.randrange(6)).encode(),
        wire.Nak(rng.randrange(256)).encode(),
        b">",
        b"Done.",
        b"*** BAD CHECKSUM",
        b"VER MK2 controller",
        wire.with_checksum(f"LISTPV POSITION {' '.join(f'{k + 1}:{c}' for k, c in enumerate(counts))}"),
    ]


def test_ten_thousand_mutated_controller_lines_never_break_the_host_parser():
    rng = random.Random(1601)
    splitter, kinds = wire.LineSplitter(), {}
    for _ in range(10_000):
        line = mutate(rng, rng.choice(_controller_corpus(rng)).rstrip(b"\r\n"))
        for part in splitter.feed(line + rng.choice([b"\r\n", b"\n", b"\r", b""])):
            msg = wire.parse_controller_line(part)
            kinds[type(msg).__name__] = kinds.get(type(msg).__name__, 0) + 1
            if isinstance(msg, wire.StateFrame):  # a frame that passes its checksum is complete and in range
                assert len(msg.counts) == 5 and 0 <= msg.seq <= 255
    assert kinds.get("Garbled", 0) > 2000 and sum(kinds.values()) > 6000, kinds  # unterminated lines join the next


def _host_corpus(rng: random.Random) -> list[bytes]:
    counts = tuple(rng.randrange(-300000, 300000) for _ in range(5))
    return [
        wire.SetpointFrame(rng.randrange(256), counts).encode(),
        wire.GripperFrame(rng.random() < 0.5).encode(),
        wire.ExitStream().encode(),
        wire.with_checksum("STAT"),
        wire.with_checksum("STREAM 200"),
        wire.with_checksum(f"DIMP A{rng.randrange(1, 9)}[{rng.randrange(1, 2000)}]"),
        wire.with_checksum("SETPV A1 3 " + " ".join(map(str, counts))),
        wire.with_checksum("MOVES A1 1 5 600"),
        wire.with_checksum("HOME"),
        wire.with_checksum("CHECKSUM ON"),
        b"Q*51\r",
        wire.with_checksum("OPEN"),
        b"A\r",
    ]


def test_ten_thousand_mutated_host_lines_never_move_the_simulated_controller_wrongly():
    """Into the controller: no exception, every reply a well-formed line, and the arm never leaves
    its joint limits or runs faster than the profile, whatever it was sent."""
    rng = random.Random(1602)
    profile = default_profile()
    c = Mk2Controller(profile)
    t = 0.0
    replies = 0
    sent: set[bytes] = set()
    for _ in range(10_000):
        line = mutate(rng, rng.choice(_host_corpus(rng)).rstrip(b"\r\n")) + b"\r"
        sent |= set(wire.LineSplitter().feed(line))
        t += 0.004
        c.receive(line, t)
        c.tick(t)
        for out in wire.LineSplitter().feed(c.take_output(t + 1.0)):
            replies += 1
            # its own lines are well-formed; an echo (ECHO is on until NOECHO) is what it was sent
            assert out in sent or not isinstance(wire.parse_controller_line(out), wire.Garbled), out
        q = c.model.theta
        assert np.all(q >= profile.position_min_rad - 0.02) and np.all(q <= profile.position_max_rad + 0.02), q
        assert np.all(np.abs(c.model.omega) <= profile.velocity_max_rad_s * 1.0001), c.model.omega
    assert replies > 2000 and c.counters.bad_frames + c.counters.commands > 5000
