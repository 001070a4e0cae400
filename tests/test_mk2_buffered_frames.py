"""The buffered stream's frames (mk2spec/buffered_stream.py) against docs/mk2-protocol.md,
"Buffered stream": their bytes, round trips, and that line noise never makes one."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from mk2spec import buffered_stream as bs
from mk2spec import protocol as wire

counts = st.tuples(*[st.integers(wire.COUNT_MIN, wire.COUNT_MAX)] * wire.AXES)


def test_frame_bytes_are_as_documented():
    t = bs.TickFrame(0x3F).encode()
    assert t == b"T3F*21\r" and len(t) == bs.TICK_BYTES == 7
    h = bs.HaltFrame(0x13F).encode()  # the tick goes mod 256
    assert h == b"H3F*3D\r" and len(h) == bs.HALT_BYTES == 7
    assert wire.ST_HALT == 0x40  # a W frame's status while the controller brakes on it
    b = bs.RecordFrame(0x104, (1, -1, 203333, -640000, 0)).encode()  # the tick goes mod 256
    assert b == b"B04000001FFFFFF031A45F63C00000000*35\r" and len(b) == bs.RECORD_BYTES == 37
    w = bs.BufferedState(255, (1, 2, 3, 4, -5), wire.ST_SERVO_ON | wire.ST_IN_POSITION, 8, 2, 300).encode()
    assert w == b"WFF000001000002000003000004FFFFFB090802FF*54\r\n" and len(w) == bs.BUFFERED_STATE_BYTES == 46
    assert wire.FAULTS[8] == "UNDERRUN"  # the fault code of a buffer that ran dry
    # the byte budget of the doc: 200 Hz at 115200 baud, one record a tick beside its tick frame
    assert int(bs.max_buffered_rate_hz(115200)) == 200 and bs.records_per_tick(115200, 200.0) == 1
    assert bs.records_per_tick(230400, 200.0) == 2


@given(st.integers(0, 255), counts)
def test_records_and_ticks_round_trip(tick, c):
    rec = bs.RecordFrame(tick, c)
    assert bs.parse_buffered_host_line(rec.encode()[:-1]) == rec
    assert bs.parse_buffered_host_line(bs.TickFrame(tick).encode()[:-1]) == bs.TickFrame(tick)
    assert bs.parse_buffered_host_line(bs.HaltFrame(tick).encode()[:-1]) == bs.HaltFrame(tick)


@given(st.integers(0, 255), counts, st.integers(0, 255), st.integers(0, 8), st.integers(0, 5), st.integers(0, 255))
def test_states_round_trip(tick, c, status, fault, gripper, fill):
    frame = bs.BufferedState(tick, c, status, fault, gripper, fill)
    assert bs.parse_buffered_state(frame.encode()[:-2]) == frame


@settings(max_examples=500)
@given(st.integers(0, 255), counts, st.data())
def test_a_flipped_byte_is_never_a_record_a_tick_a_halt_or_a_state(tick, c, data):
    for raw, parse, kind in (
        (bs.RecordFrame(tick, c).encode()[:-1], bs.parse_buffered_host_line, bs.RecordFrame),
        (bs.TickFrame(tick).encode()[:-1], bs.parse_buffered_host_line, bs.TickFrame),
        (bs.HaltFrame(tick).encode()[:-1], bs.parse_buffered_host_line, bs.HaltFrame),
        (bs.BufferedState(tick, c, 1, 0, 0, 7).encode()[:-2], bs.parse_buffered_state, bs.BufferedState),
    ):
        raw = bytearray(raw)
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
        assert not isinstance(parse(bytes(raw)), kind)  # the XOR checksum catches every single-byte error


@settings(max_examples=1000)
@given(st.binary(max_size=60))
def test_arbitrary_bytes_never_raise_and_frames_always_check(raw):
    for parse in (bs.parse_buffered_host_line, bs.parse_buffered_state):
        msg = parse(raw)
        if isinstance(msg, (bs.RecordFrame, bs.TickFrame, bs.HaltFrame, bs.BufferedState)):
            assert raw[-3:-2] == b"*" and wire.checksum(raw[:-3]).encode() == raw[-2:]
        else:
            assert msg is None or isinstance(msg, wire.Garbled)


def test_the_slip_frame_is_as_documented_and_no_reply_reads_as_one():
    """D qq dd: at tick qq the arm runs the rows dd ticks behind (the start's gate); the replies a
    streaming host may still get ("Done." to the leave) are not slip frames."""
    d = bs.SlipFrame(0x3F, 40).encode()
    assert d == b"D3F28*3B\r\n" and len(d) == bs.SLIP_BYTES == 10
    assert bs.parse_buffered_state(d[:-2]) == bs.SlipFrame(0x3F, 40)
    assert bs.parse_buffered_state(b"Done.") is None
    flipped = bytearray(d[:-2])
    flipped[4] ^= 0x01
    assert isinstance(bs.parse_buffered_state(bytes(flipped)), wire.Garbled)
    # 500 bytes/s while the rows run behind, beside the W frames' 9 200: within the downlink
    assert bs.SLIP_BYTES * 200 / bs.SLIP_REPORT_TICKS + bs.BUFFERED_STATE_BYTES * 200 < 0.9 * 11520
