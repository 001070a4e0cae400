from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mk2spec import protocol as wire

counts = st.tuples(*[st.integers(wire.COUNT_MIN, wire.COUNT_MAX)] * wire.AXES)


def test_frame_bytes_are_as_documented():
    f = wire.SetpointFrame(7, (1, -1, 203333, -640000, 0)).encode()
    assert f == b"S07000001FFFFFF031A45F63C00000000*27\r" and len(f) == wire.SETPOINT_BYTES == 37
    r = wire.StateFrame(255, (1, 2, 3, 4, -5), wire.ST_SERVO_ON | wire.ST_IN_POSITION, 0).encode()
    assert r == b"RFF000001000002000003000004FFFFFB090000*5B\r\n" and len(r) == wire.STATE_BYTES == 44
    held = wire.StateFrame(255, (1, 2, 3, 4, -5), wire.ST_SERVO_ON | wire.ST_IN_POSITION, 0, 2).encode()
    assert held == b"RFF000001000002000003000004FFFFFB090002*59\r\n"  # gripper 2: holding
    assert wire.Nak(3).encode() == b"N03*4D\r\n" and wire.ExitStream().encode() == b"X*58\r"
    assert wire.GripperFrame(True).encode() == b"GC*04\r" and wire.GripperFrame(False).encode() == b"GO*08\r"
    assert wire.parse_host_line(b"GC*04") == wire.GripperFrame(True)
    assert isinstance(wire.parse_host_line(b"GC*05"), wire.Garbled)


@given(st.integers(0, 255), counts)
def test_setpoints_round_trip(seq, c):
    frame = wire.SetpointFrame(seq, c)
    assert wire.parse_host_line(frame.encode()[:-1]) == frame


@given(st.integers(0, 255), counts, st.integers(0, 255), st.integers(0, 255), st.integers(0, 5))
def test_states_round_trip(seq, c, status, fault, gripper):
    frame = wire.StateFrame(seq, c, status, fault, gripper)
    assert wire.parse_controller_line(frame.encode()[:-2]) == frame


@settings(max_examples=500)
@given(st.integers(0, 255), counts, st.data())
def test_a_flipped_byte_is_never_a_frame(seq, c, data):
    raw = bytearray(wire.SetpointFrame(seq, c).encode()[:-1])
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= data.draw(st.integers(1, 255))
    parsed = wire.parse_host_line(bytes(raw))
    assert not isinstance(parsed, wire.SetpointFrame)  # the XOR checksum catches every single-byte error


@settings(max_examples=2000)
@given(st.binary(max_size=80))
def test_arbitrary_bytes_never_raise_and_frames_always_check(raw):
    for parse in (wire.parse_controller_line, wire.parse_host_line):
        msg = parse(raw)  # never raises
        if isinstance(msg, (wire.StateFrame, wire.SetpointFrame, wire.Nak, wire.ProgramState)) or getattr(
            msg, "checked", False
        ):
            body, cs = raw[:-3], raw[-2:]
            assert raw[-3:-2] == b"*" and wire.checksum(body).encode() == cs


@settings(max_examples=500)
@given(st.integers(1, 999), counts, st.data())
def test_a_flipped_byte_never_makes_a_checked_command(i, c, data):
    """Program-mode lines carry *HH too: a corrupted SETPV is never a checked command."""
    line = wire.setpv("S1", i, c).encode()[:-1]
    assert wire.parse_host_line(line) == wire.Command("SETPV", (f"S1[{i}]", *map(str, c)), checked=True)
    raw = bytearray(line)
    k = data.draw(st.integers(0, len(raw) - 1))
    raw[k] ^= data.draw(st.integers(1, 255))
    parsed = wire.parse_host_line(bytes(raw))
    assert not getattr(parsed, "checked", False)


def test_program_mode_lines():
    assert wire.parse_controller_line(b">") == wire.Prompt()
    assert wire.parse_controller_line(b"Done.") == wire.Done()
    err = wire.parse_controller_line(b"*** IMPACT PROTECTION ACTIVATED")
    assert isinstance(err, wire.ErrorLine) and err.text == "IMPACT PROTECTION ACTIVATED"
    assert wire.parse_host_line(b"stream 200") == wire.Command("STREAM", ("200",))
    assert wire.parse_host_line(b"STAT") == wire.Command("STAT")
    assert isinstance(wire.parse_controller_line(b"NOECHO"), wire.Text)  # an echo, not a NAK
    assert wire.parse_host_line(b"STAT*" + wire.checksum(b"STAT").encode()) == wire.Command("STAT", checked=True)
    assert wire.Poll().encode() == b"Q*51\r" and wire.parse_host_line(b"Q*51") == wire.Poll(checked=True)
    bad = wire.parse_host_line(b"STAT*00")
    assert isinstance(bad, wire.Garbled) and bad.reason == f"bad checksum 00 (computed {wire.checksum(b'STAT')})"


def test_program_state_frames_round_trip_and_wrap():
    st_ = wire.ProgramState(3, wire.MS_WRAP - 5, wire.MS_WRAP - 900, wire.NO_TIME, (1, -2, 3, -400000, 5), 0x0B, 0)
    raw = st_.encode()
    assert len(raw) == wire.PROGRAM_STATE_BYTES and wire.parse_controller_line(raw[:-2]) == st_


@settings(max_examples=1000)
@given(st.binary(max_size=120))
def test_checksum_is_the_xor_of_the_bytes(raw):
    x = 0
    for b in raw:
        x ^= b
    assert wire.checksum(raw) == f"{x:02X}"


@settings(max_examples=500)
@given(st.integers(0, 255), counts, st.integers(0, 255), st.integers(0, 255), st.data())
def test_a_flipped_byte_is_never_a_state_frame(seq, c, status, fault, data):
    raw = bytearray(wire.StateFrame(seq, c, status, fault).encode()[:-2])
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= data.draw(st.integers(1, 255))
    assert not isinstance(wire.parse_controller_line(bytes(raw)), wire.StateFrame)


class _ByteAtATimeSplitter:
    """The splitter's specification, one byte at a time: lines end at CR or LF, empty ones are
    dropped, a line over `limit` bytes is counted once and dropped up to its end."""

    def __init__(self, limit):
        self.limit, self.buf, self.discarding, self.overflows = limit, bytearray(), False, 0

    def feed(self, data):
        out = []
        for b in data:
            if b in (0x0D, 0x0A):
                if self.buf and not self.discarding:
                    out.append(bytes(self.buf))
                self.buf.clear()
                self.discarding = False
            elif not self.discarding:
                self.buf.append(b)
                if len(self.buf) > self.limit:
                    self.buf.clear()
                    self.discarding = True
                    self.overflows += 1
        return out


@settings(max_examples=1000)
@given(st.lists(st.sampled_from([b"\r", b"\n", b"\r\n", b"x", b"R0A1B", b"*5C", b"y" * 7]), max_size=40), st.data())
def test_line_splitter_matches_its_byte_at_a_time_specification(pieces, data):
    stream = b"".join(pieces)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    fast, ref = wire.LineSplitter(limit=10), _ByteAtATimeSplitter(limit=10)
    got, want = [], []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        got += fast.feed(stream[a:b])
        want += ref.feed(stream[a:b])
    assert got == want and fast.overflows == ref.overflows


def test_line_splitter_and_overflow():
    sp = wire.LineSplitter(limit=10)
    assert sp.feed(b"ab\rcd\r\n\nef") == [b"ab", b"cd"]
    assert sp.feed(b"g\r") == [b"efg"]
    assert sp.feed(b"x" * 20 + b"\r") == [] and sp.overflows == 1


@pytest.mark.parametrize("baud, rate", [(9600, 17.5), (115200, 209.5), (230400, 418.9), (1_000_000, 1818.2)])
def test_byte_budget_and_highest_safe_rate(baud, rate):
    assert wire.max_stream_rate_hz(baud) == pytest.approx(rate, abs=0.1)
    budget = wire.byte_budget(baud, 250.0)
    assert budget["bytes_per_tick"] == pytest.approx(baud / 10 / 250)
    assert (budget["downlink_load"] <= 0.8) == (rate >= 250.0)


def test_stream_interpolator_is_exact_for_quadratics():
    from firmware_sim.stream import StreamInterpolator

    T = 0.005
    s = StreamInterpolator(T)
    a = np.array([3.0, -2.0])
    outs = [s.push(0.5 * a * (k * T) ** 2) for k in range(6)]
    p, v, acc = outs[-1]  # applies sample 4 when 5 arrives
    assert np.allclose(p, 0.5 * a * (4 * T) ** 2) and np.allclose(v, a * 4 * T) and np.allclose(acc, a)


def test_stream_interpolator_is_exact_across_skipped_ticks():
    """The host's sequence numbers count ticks: samples 1 and 4 periods apart are still exact."""
    from firmware_sim.stream import StreamInterpolator

    T = 0.005
    s = StreamInterpolator(T)
    a, v0 = np.array([3.0, -2.0]), np.array([0.4, 0.1])
    ticks = [0, 1, 2, 6, 7]  # the host skipped ticks 3, 4, 5

    def q(k):
        return v0 * k * T + 0.5 * a * (k * T) ** 2

    outs = [s.push(q(k), k - prev) for prev, k in pairwise([ticks[0] - 1] + ticks)]
    p, v, acc = outs[3]  # sample at tick 2, with neighbours at ticks 1 and 6
    assert np.allclose(p, q(2)) and np.allclose(v, v0 + a * 2 * T) and np.allclose(acc, a)
    p, v, acc = outs[4]  # sample at tick 6, with neighbours at ticks 2 and 7
    assert np.allclose(p, q(6)) and np.allclose(v, v0 + a * 6 * T) and np.allclose(acc, a)
