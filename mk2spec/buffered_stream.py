"""The MK2 stream's buffered form (docs/mk2-protocol.md, "Buffered stream"): the controller holds
the future the host sent and runs it on its own clock, so a host stall within it never reaches the
arm. Frames, as the plain stream's: ASCII, fixed length, checksum = XOR of the bytes before '*'.

    host -> controller   T qq *hh \\r                        7 bytes: the host's tick qq (mod 256)
    host -> controller   B qq pppppp x5 *hh \\r              37 bytes: a record, the axes' counts at tick qq
    host -> controller   H qq *hh \\r                        7 bytes: halt: brake along the rows held from
                                                            tick qq's row on, to rest, and hold (no fault)
    controller -> host   W qq pppppp x5 ss ff gg ll *hh \\r\\n 46 bytes: the state at tick qq, and the
                                                            records ll (hex) held beyond it
    controller -> host   D qq dd *hh \\r\\n                   10 bytes: at tick qq the arm runs the rows
                                                            dd ticks behind it (the start's gate)

Started by `STREAM <rate_hz> BUFFER <record_ticks> [START <ticks>]`: records lie on every
record_ticks-th tick of the host's numbering; a record replaces the controller's records from its
tick on. START: a motion from rest waits at its last row at rest until the controller holds that
many ticks beyond it (mk2spec.row_buffer, the start's gate); the D frame says by how much its rows
then run behind the host's ticks, after the W frame of a tick whose slip changed and of every
SLIP_REPORT_TICKS-th tick while it is not 0, and once more when it is back to 0. The halt (an
operator's stop: mk2spec.row_buffer's `halt`) needs no more of the line than its 7 bytes: the
controller holds the future it brakes along. Records that come while it brakes are dropped; the
W frames carry ST_HALT (mk2spec.protocol) from the H frame until the arm is at rest on the path,
where the controller holds and takes records again. A tick frame is the clock (the controller
locks its own to them, mk2spec.tick_clock) and asks for the state, sampled at the tick; G
(gripper) and X (leave) are the plain stream's, and a line refused for its checksum is answered N
with the last tick heard (the host then sends its window again).
Everything here is pure: bytes in, values out; the parser never raises.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from mk2spec.protocol import AXES, COUNT_MAX, COUNT_MIN, Garbled, LineKind, _signed, _xor_bytes

_KIND = LineKind.BUFFERED_FRAME

TICK_BYTES = 1 + 2 + 3 + 1  # 7
HALT_BYTES = TICK_BYTES  # H qq *hh CR
RECORD_BYTES = 1 + 2 + 6 * AXES + 3 + 1  # 37
BUFFERED_STATE_BYTES = 1 + 2 + 6 * AXES + 2 + 2 + 2 + 2 + 3 + 2  # 46
SLIP_BYTES = 1 + 2 + 2 + 3 + 2  # 10
SLIP_REPORT_TICKS = 4  # while the rows run behind: a D frame every 4th tick (500 bytes/s at 200 Hz)
TICK_MODULUS = 256  # a frame's tick: two hex digits
FILL_MAX = 0xFF
# A record's tick is read within [now - RECORD_BEHIND_TICKS, now - RECORD_BEHIND_TICKS + 256) of the
# controller's clock: the host may send records up to 216 ticks ahead.
RECORD_BEHIND_TICKS = 40

_RECORD = re.compile(rb"B([0-9A-F]{2})([0-9A-F]{30})\*([0-9A-F]{2})")
_TICK = re.compile(rb"T([0-9A-F]{2})\*([0-9A-F]{2})")
_HALT = re.compile(rb"H([0-9A-F]{2})\*([0-9A-F]{2})")
_SLIP = re.compile(rb"D([0-9A-F]{2})([0-9A-F]{2})\*([0-9A-F]{2})")
_STATE = re.compile(rb"W([0-9A-F]{2})([0-9A-F]{30})([0-9A-F]{2})([0-9A-F]{2})([0-9A-F]{2})([0-9A-F]{2})\*([0-9A-F]{2})")


def _counts_hex(counts) -> bytes:
    if len(counts) != AXES or min(counts) < COUNT_MIN or max(counts) > COUNT_MAX:
        raise ValueError(f"buffered stream: {AXES} counts within 24 bits expected, got {counts!r}")
    return b"%06X" * AXES % tuple(int(c) & 0xFFFFFF for c in counts)


def _counts(field: bytes) -> tuple[int, ...]:
    v = int(field, 16)
    return tuple(_signed(v >> (24 * (AXES - 1 - i)) & 0xFFFFFF) for i in range(AXES))


def _framed(raw: bytes, end: bytes) -> bytes:
    return raw + b"*%02X" % _xor_bytes(raw) + end


@dataclass(frozen=True)
class TickFrame:
    tick: int

    def encode(self) -> bytes:
        return _framed(b"T%02X" % (self.tick & 0xFF), b"\r")


@dataclass(frozen=True)
class HaltFrame:
    tick: int  # the host's tick whose row the brake begins at

    def encode(self) -> bytes:
        return _framed(b"H%02X" % (self.tick & 0xFF), b"\r")


@dataclass(frozen=True)
class RecordFrame:
    tick: int
    counts: tuple[int, ...]

    def encode(self) -> bytes:
        return _framed(b"B%02X" % (self.tick & 0xFF) + _counts_hex(self.counts), b"\r")


@dataclass(frozen=True)
class BufferedState:
    tick: int
    counts: tuple[int, ...]
    status: int
    fault: int
    gripper: int
    fill_records: int

    def encode(self) -> bytes:
        tail = b"%02X%02X%02X%02X" % (
            self.status & 0xFF,
            self.fault & 0xFF,
            self.gripper & 0xFF,
            min(self.fill_records, FILL_MAX),
        )
        return _framed(b"W%02X" % (self.tick & 0xFF) + _counts_hex(self.counts) + tail, b"\r\n")


@dataclass(frozen=True)
class SlipFrame:
    tick: int
    slip_ticks: int  # the rows the arm runs are this many ticks behind `tick`

    def encode(self) -> bytes:
        return _framed(b"D%02X%02X" % (self.tick & 0xFF, min(self.slip_ticks, 0xFF)), b"\r\n")


def parse_buffered_host_line(line: bytes) -> TickFrame | RecordFrame | HaltFrame | Garbled | None:
    """A tick, record or halt frame (without its CR); None: not one of them (the plain stream's
    parser takes it); Garbled: one of them whose checksum or length fails."""
    head = line[:1]
    if head not in (b"T", b"B", b"H") or b" " in line:
        return None
    if head == b"H":
        m = _HALT.fullmatch(line)
        if m is None:
            return Garbled("halt frame: malformed", line, _KIND, True) if len(line) == HALT_BYTES - 1 else None
        if _xor_bytes(line[:-3]) != int(m[2], 16):
            return Garbled("halt frame: bad checksum", line, _KIND, True)
        return HaltFrame(int(m[1], 16))
    if head == b"T" and (m := _TICK.fullmatch(line)) is not None:
        if _xor_bytes(line[:-3]) == int(m[2], 16):
            return TickFrame(int(m[1], 16))
        return Garbled("tick frame: bad checksum", line, _KIND, True)
    if head == b"B" and (m := _RECORD.fullmatch(line)) is not None:
        if _xor_bytes(line[:-3]) == int(m[3], 16):
            return RecordFrame(int(m[1], 16), _counts(m[2]))
        return Garbled("record frame: bad checksum", line, _KIND, True)
    if head == b"B" and len(line) == RECORD_BYTES - 1 or head == b"T" and len(line) == TICK_BYTES - 1:
        return Garbled(f"{'record' if head == b'B' else 'tick'} frame: malformed", line, _KIND, True)
    return None


def parse_buffered_state(line: bytes) -> BufferedState | SlipFrame | Garbled | None:
    """A W or D frame (without its CR LF); None: neither (a D line of another length is a reply:
    "Done.")."""
    if line[:1] == b"D" and len(line) == SLIP_BYTES - 2:
        m = _SLIP.fullmatch(line)
        if m is None:
            return Garbled("slip frame: malformed", line, _KIND)
        if _xor_bytes(line[:-3]) != int(m[3], 16):
            return Garbled("slip frame: bad checksum", line, _KIND, True)
        return SlipFrame(int(m[1], 16), int(m[2], 16))
    if line[:1] != b"W":
        return None
    m = _STATE.fullmatch(line)
    if m is None:
        return Garbled(f"buffered state: frame of {len(line)} bytes", line, _KIND)
    if _xor_bytes(line[:-3]) != int(m[7], 16):
        return Garbled("buffered state: bad checksum", line, _KIND, True)
    return BufferedState(int(m[1], 16), _counts(m[2]), int(m[3], 16), int(m[4], 16), int(m[5], 16), int(m[6], 16))


def records_per_tick(baud: int, rate_hz: float, share: float = 0.85) -> int:
    """Records a tick may send beside its tick frame within `share` of the uplink (at least one)."""
    room = share * baud / 10.0 / rate_hz - TICK_BYTES
    return max(1, int(room // RECORD_BYTES))


def max_buffered_rate_hz(baud: int, utilisation: float = 0.8) -> float:
    """The highest tick rate whose state frames fill at most `utilisation` of the downlink."""
    return baud / 10.0 * utilisation / BUFFERED_STATE_BYTES
