"""The MK2 wire protocol: the contract between the serial driver and the (simulated) controller.

ACL-style text lines for set-up and program mode, and compact checksummed frames for the
setpoint stream (docs/mk2-protocol.md has the whole grammar and the byte budget).

Stream frames (ASCII, fixed length, checksum = XOR of every byte before '*', two hex digits):

    host -> controller   S qq pppppp x5 *hh \\r          37 bytes: setpoint, axis counts (24-bit two's complement)
    controller -> host   R qq pppppp x5 ss ff gg *hh \\r\\n  44 bytes: state after setpoint qq (gg: gripper)
    host -> controller   G c *hh \\r                       6 bytes: gripper, c = C (close) or O (open)
    controller -> host   N qq *hh \\r\\n                    8 bytes: frame rejected; qq is the last good sequence
    host -> controller   X *58 \\r                          leave stream mode
    host -> controller   Q *51 \\r                           program mode: poll (checksummed, as every line)
    controller -> host   P kk tttttt ssssss aaaaaa pppppp x5 ss ff gg cccccc *hh \\r\\n
                                                           68 bytes: motion kk, controller clock, its
                                                           start and arrival (ms), counts, status, fault,
                                                           gripper and when it entered that state (ms)

The gripper's state gg is mk2spec.gripper's code (0 open, 1 closing, 2 holding, 3 empty, 4 opening,
5 fault). In program mode the gripper takes the ACL commands OPEN and CLOSE (answered Done. at
once; the fingers move on their own and the polls report them).

Everything here is pure: bytes in, values out. The parsers never raise: anything malformed comes
back as `Garbled` with the reason, and a frame is only ever returned when its checksum holds.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

AXES = 5
COUNT_BITS = 24
COUNT_MIN, COUNT_MAX = -(1 << (COUNT_BITS - 1)), (1 << (COUNT_BITS - 1)) - 1

# Status bits of an R frame.
ST_SERVO_ON = 0x01
ST_HOMED = 0x02
ST_MOVING = 0x04
ST_IN_POSITION = 0x08
ST_PROTECTIVE_STOP = 0x10
ST_FAULT = 0x20
ST_HALT = 0x40  # the buffered stream's W frames: the host's halt, from its H frame until at rest on the path

# Fault codes of an R frame (and the *** lines of program mode).
FAULTS = {
    0: None,
    1: "WATCHDOG",
    2: "EXCESSIVE ERROR",
    3: "IMPACT",
    4: "AXIS LIMIT",
    5: "HOST_ERROR",
    6: "CONTROL DISABLED",
    7: "LATE POINT",  # a streamed motion reached a point not yet on the controller
    8: "UNDERRUN",  # the buffered stream ran dry while moving: stopped along its rows' path
}
FAULT_LATE_POINT = FAULTS[7]
FAULT_CODES = {v: k for k, v in FAULTS.items() if v}

SETPOINT_BYTES = 1 + 2 + 6 * AXES + 3 + 1  # 37
STATE_BYTES = 1 + 2 + 6 * AXES + 2 + 2 + 2 + 3 + 2  # 44
POLL_BYTES = 5  # "Q*51\r"
PROGRAM_STATE_BYTES = 1 + 2 + 3 * 6 + 6 * AXES + 2 + 2 + 2 + 6 + 3 + 2  # 68
MS_WRAP = 1 << 24  # controller milliseconds on the wire: 24 bits, about 4.7 hours
NO_TIME = MS_WRAP - 1  # "not yet" (not started, not arrived)
# Program mode's host watchdog: a host silent this long while motions are queued stops the arm.
# 0.5 s until the host says otherwise (`HOSTWD ms`, within these bounds).
HOST_WATCHDOG_S = 0.5
HOST_WATCHDOG_MS = (100, 5000)


def _xor_bytes(body: bytes) -> int:
    """The XOR of all bytes: the body read as one integer, folded in halves down to 8 bits
    (a handful of integer operations instead of one Python step per byte: it runs every tick)."""
    x, width = int.from_bytes(body, "little"), 8 << (len(body) - 1).bit_length() if body else 8
    while width > 8:
        width //= 2
        x = (x >> width) ^ (x & ((1 << width) - 1))
    return x


def checksum(body: bytes) -> str:
    return f"{_xor_bytes(body):02X}"


def _hex24(v: int) -> str:
    if not COUNT_MIN <= v <= COUNT_MAX:
        raise ValueError(f"count {v} does not fit in {COUNT_BITS} bits")
    return f"{v & 0xFFFFFF:06X}"


def _signed24(text: str) -> int:
    return _signed(int(text, 16))


def _signed(v: int) -> int:
    return v - (1 << 24) if v & 0x800000 else v


_SETPOINT_FORMAT = b"S%02X" + b"%06X" * AXES


def _frame(body: str, end: bytes) -> bytes:
    raw = body.encode("ascii")
    return raw + b"*" + checksum(raw).encode() + end


# --- values ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SetpointFrame:
    seq: int
    counts: tuple[int, ...]

    def encode(self) -> bytes:
        return encode_setpoint(self.seq, self.counts)


def encode_setpoint(seq: int, counts) -> bytes:
    """SetpointFrame(seq, counts).encode() without the frame object: the stream's every tick."""
    if len(counts) == AXES and COUNT_MIN <= min(counts) and max(counts) <= COUNT_MAX:
        raw = _SETPOINT_FORMAT % (seq & 0xFF, *[v & 0xFFFFFF for v in counts])
        return raw + b"*%02X\r" % _xor_bytes(raw)
    return _frame("S" + f"{seq & 0xFF:02X}" + "".join(_hex24(v) for v in counts), b"\r")


@dataclass(frozen=True)
class StateFrame:
    seq: int
    counts: tuple[int, ...]
    status: int
    fault: int
    gripper: int = 0

    def encode(self) -> bytes:
        return _frame(
            "R"
            + f"{self.seq & 0xFF:02X}"
            + "".join(_hex24(c) for c in self.counts)
            + f"{self.status & 0xFF:02X}{self.fault & 0xFF:02X}{self.gripper & 0xFF:02X}",
            b"\r\n",
        )

    @property
    def fault_name(self) -> str | None:
        return FAULTS.get(self.fault, f"FAULT {self.fault}")


@dataclass(frozen=True)
class ProgramState:
    """Program mode's answer to a poll: the motion the controller reports on (the one running,
    else the last one started; numbered from 0 after CLRBUF, mod 256), the controller's clock at
    the sample and that motion's start and arrival (ms mod 2^24, NO_TIME for not yet), the axis
    counts, status bits and fault code."""

    motion: int
    clock_ms: int
    started_ms: int
    arrived_ms: int
    counts: tuple[int, ...]
    status: int
    fault: int
    gripper: int = 0
    gripper_ms: int = NO_TIME  # when the gripper entered its state (controller clock), NO_TIME: never

    def encode(self) -> bytes:
        return _frame(
            "P"
            + f"{self.motion & 0xFF:02X}"
            + "".join(f"{t % MS_WRAP:06X}" for t in (self.clock_ms, self.started_ms, self.arrived_ms))
            + "".join(_hex24(c) for c in self.counts)
            + f"{self.status & 0xFF:02X}{self.fault & 0xFF:02X}{self.gripper & 0xFF:02X}"
            + f"{self.gripper_ms % MS_WRAP:06X}",
            b"\r\n",
        )

    @property
    def fault_name(self) -> str | None:
        return FAULTS.get(self.fault, f"FAULT {self.fault}")


@dataclass(frozen=True)
class Poll:
    checked: bool = False

    def encode(self) -> bytes:
        return with_checksum("Q")


@dataclass(frozen=True)
class Nak:
    seq: int

    def encode(self) -> bytes:
        return _frame(f"N{self.seq & 0xFF:02X}", b"\r\n")


@dataclass(frozen=True)
class ExitStream:
    def encode(self) -> bytes:
        return _frame("X", b"\r")


@dataclass(frozen=True)
class GripperFrame:
    """Stream mode: close (True) or open the gripper; the state frames report its progress."""

    close: bool

    def encode(self) -> bytes:
        return _frame("G" + ("C" if self.close else "O"), b"\r")


@dataclass(frozen=True)
class Command:
    """A program-mode command line: a verb and its arguments (ACL style). `checked`: it came with
    a valid `*HH` checksum (the driver sends every line so; `CHECKSUM ON` makes the controller
    refuse lines without one)."""

    verb: str
    args: tuple[str, ...] = ()
    checked: bool = False

    def encode(self, checksummed: bool = True) -> bytes:
        return with_checksum(" ".join((self.verb, *self.args)), checksummed)


def with_checksum(text: str, checksummed: bool = True) -> bytes:
    """A program-mode line with its `*HH` suffix (XOR of the bytes before it) and CR."""
    raw = text.encode("ascii")
    return (raw + b"*" + checksum(raw).encode() if checksummed else raw) + b"\r"


@dataclass(frozen=True)
class Prompt:
    pass


@dataclass(frozen=True)
class Done:
    pass


class Refusal(StrEnum):
    """What a '*** ' reply to a command says, as far as the host acts on it."""

    BAD_CHECKSUM = "BAD CHECKSUM"  # the line arrived garbled: never executed, send it again
    CHECKSUM_REQUIRED = "CHECKSUM REQUIRED"  # the same, its '*' lost on the way
    QUEUE_HALTED = "QUEUE HALTED"  # a queued close ended empty: nothing more is queued until CLRBUF
    OTHER = "other"  # any other refusal: the command was not taken


@dataclass(frozen=True)
class ErrorLine:
    """A '*** ' line: the controller's error or warning, with its fault code when it is a known one."""

    text: str

    @property
    def code(self) -> int | None:
        return FAULT_CODES.get(self.text.split(":")[0].strip())

    @property
    def refusal(self) -> Refusal:
        head = self.text.split(":")[0].strip()
        return Refusal(head) if head in Refusal._value2member_map_ else Refusal.OTHER


@dataclass(frozen=True)
class Text:
    text: str


class LineKind(StrEnum):
    """What a garbled line was taken for (by its first byte and shape)."""

    PROGRAM_STATE = "program state"
    STATE_FRAME = "state frame"
    NAK = "nak"
    SETPOINT_FRAME = "setpoint frame"
    BUFFERED_FRAME = "buffered stream frame"  # mk2spec.buffered_stream
    COMMAND = "command"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class Garbled:
    reason: str
    raw: bytes
    looks_like: LineKind = LineKind.UNKNOWN
    bad_checksum: bool = False  # its checksum failed or is missing: line noise, never executed


_HEX = re.compile(rb"\A[0-9A-F]+\Z")
_CHECKSUM_SUFFIX = re.compile(rb"\*[0-9A-F]{2}\Z")
_PRINTABLE = re.compile(rb"\A[\x20-\x7e]*\Z")
_STATE_FRAME = re.compile(
    rb"\AR([0-9A-F]{2})([0-9A-F]{%d})([0-9A-F]{2})([0-9A-F]{2})([0-9A-F]{2})\*([0-9A-F]{2})\Z" % (6 * AXES)
)


def _check_frame(line: bytes, length: int, kind: LineKind) -> tuple[bytes | None, Garbled | None]:
    """The frame's body when its length, characters and checksum hold, else (None, why)."""
    if len(line) != length:
        return None, Garbled(f"{kind}: frame of {len(line)} bytes, expected {length}", line, kind)
    body, star, cs = line[:-3], line[-3:-2], line[-2:]
    if star != b"*" or not _HEX.match(cs):
        return None, Garbled(f"{kind}: no checksum", line, kind, True)
    if not _HEX.match(body[1:]):
        return None, Garbled(f"{kind}: non-hex field", line, kind)
    if checksum(body) != cs.decode():
        return None, Garbled(f"{kind}: bad checksum {cs.decode()} (computed {checksum(body)})", line, kind, True)
    return body, None


def parse_controller_line(line: bytes) -> StateFrame | ProgramState | Nak | Prompt | Done | ErrorLine | Text | Garbled:
    """One line from the controller (without its line end)."""
    if not _PRINTABLE.match(line):
        return Garbled("non-printable bytes", line)
    if line[:1] == b"P" and b"*" in line and b" " not in line:
        body, why = _check_frame(line, PROGRAM_STATE_BYTES - 2, LineKind.PROGRAM_STATE)
        if body is None:
            return why
        f = body[3:].decode()
        times = [int(f[6 * i : 6 * i + 6], 16) for i in range(3)]
        counts = tuple(_signed24(f[18 + 6 * i : 24 + 6 * i]) for i in range(AXES))
        return ProgramState(
            int(body[1:3], 16),
            *times,
            counts,
            int(f[48:50], 16),
            int(f[50:52], 16),
            int(f[52:54], 16),
            int(f[54:60], 16),
        )
    good = _STATE_FRAME.match(line)  # the stream's every frame: one match, then the checksum
    if good is not None and _xor_bytes(line[:-3]) == int(good[6], 16):
        counts = int(good[2], 16)
        return StateFrame(
            int(good[1], 16),
            tuple(_signed(counts >> (24 * (AXES - 1 - i)) & 0xFFFFFF) for i in range(AXES)),
            int(good[3], 16),
            int(good[4], 16),
            int(good[5], 16),
        )
    if line[:1] == b"R" and b"*" in line and b" " not in line:  # not a good frame: why not
        body, why = _check_frame(line, STATE_BYTES - 2, LineKind.STATE_FRAME)
        if body is None:
            return why
        fields = body[3:].decode()
        counts = tuple(_signed24(fields[6 * i : 6 * i + 6]) for i in range(AXES))
        return StateFrame(
            int(body[1:3], 16), counts, int(fields[30:32], 16), int(fields[32:34], 16), int(fields[34:36], 16)
        )
    if line[:1] == b"N" and b"*" in line and b" " not in line:
        body, why = _check_frame(line, 6, LineKind.NAK)
        if body is None:
            return why
        return Nak(int(body[1:3], 16))
    text = line.decode("ascii").strip()
    if text == ">":
        return Prompt()
    if text == "Done.":
        return Done()
    if text.startswith("***"):
        return ErrorLine(text[3:].strip())
    return Text(text)


def parse_host_line(line: bytes) -> SetpointFrame | ExitStream | GripperFrame | Poll | Command | Garbled:
    """One line from the host (without its CR), as the controller reads it."""
    if not _PRINTABLE.match(line):
        return Garbled("non-printable bytes", line)
    if (
        line[:1] == b"S"
        and b" " not in line
        and (len(line) == SETPOINT_BYTES - 1 or (b"*" in line and _HEX.match(line[1:3] or b"-")))
    ):
        body, why = _check_frame(line, SETPOINT_BYTES - 1, LineKind.SETPOINT_FRAME)
        if body is None:
            return why
        fields = body[3:].decode()
        return SetpointFrame(int(body[1:3], 16), tuple(_signed24(fields[6 * i : 6 * i + 6]) for i in range(AXES)))
    if line == b"X*58":
        return ExitStream()
    if line in (b"GC*04", b"GO*08"):
        return GripperFrame(line == b"GC*04")
    checked = False
    if _CHECKSUM_SUFFIX.search(line):
        body, cs = line[:-3], line[-2:].decode()
        if checksum(body) != cs:
            return Garbled(f"bad checksum {cs} (computed {checksum(body)})", line, LineKind.COMMAND, True)
        line, checked = body, True
    if line == b"Q":
        return Poll(checked)
    parts = line.decode("ascii").split()
    if not parts:
        return Garbled("empty line", line)
    return Command(parts[0].upper(), tuple(parts[1:]), checked)


class LineSplitter:
    """Bytes from a port, cut into lines at CR or LF; a line longer than `limit` is garbage."""

    def __init__(self, limit: int = 256):
        self.limit = limit
        self._buf = bytearray()
        self._discarding = False  # after an overflow, until the next line end
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The lines completed by `data` (empty ones dropped). Cut with bytes methods, not byte by
        byte: the tick feeds every state frame through here."""
        parts = data.replace(b"\n", b"\r").split(b"\r")
        tail = parts.pop()  # after the last line end: the start of a line still to come
        out = []
        for part in parts:
            if self._discarding:  # the rest of a line already counted as an overflow
                self._discarding = False
            else:
                line = bytes(self._buf) + part if self._buf else part
                if len(line) > self.limit:
                    self.overflows += 1
                elif line:
                    out.append(line)
            self._buf.clear()
        if tail and not self._discarding:
            self._buf += tail
            if len(self._buf) > self.limit:
                self._buf.clear()
                self._discarding = True
                self.overflows += 1
        return out


# --- program-mode commands (ACL style; docs/mk2-protocol.md) ---------------------------------------
def dimp(vector: str, points: int) -> Command:
    """Define position vector `vector` of `points` points."""
    return Command("DIMP", (vector, str(points)))


def setpv(vector: str, index: int, counts) -> Command:
    """Set point `index` (1-based, as ACL counts) of `vector`, every axis, in encoder counts."""
    return Command("SETPV", (f"{vector}[{index}]", *(str(int(c)) for c in counts)))


def moves(
    vector: str, first: int, last: int, duration_ms: int, stream: bool = False, item: int | None = None
) -> Command:
    """Queue a motion through points first..last of `vector` taking duration_ms (milliseconds:
    our dialect; ACL's MOVES counts hundredths, too coarse for a minimum-time profile). `stream`:
    it runs on the points set since the vector's last MOVES, the others come while it runs
    (docs/mk2-protocol.md, "Streamed start"). `item`: the host's id for it on the queue (`ID kk`,
    mod 256, numbered lines only: "Queue items with ids")."""
    args = (vector, str(first), str(last), str(int(duration_ms)))
    args = (*args, "STREAM") if stream else args
    return Command("MOVES", args if item is None else (*args, "ID", f"{item & 0xFF:02X}"))


def qgrip(close: bool, item: int | None = None) -> Command:
    """Queue a gripper action after the queued motions (a close that ends empty halts the queue);
    `item`: the host's id for it, as for MOVES."""
    args = ("CLOSE" if close else "OPEN",)
    return Command("QGRIP", args if item is None else (*args, "ID", f"{item & 0xFF:02X}"))


def mstat(index: int) -> Command:
    """Ask for queued item `index`'s state and stamps (`index` mod 256: the controller's number
    for it, or the host's id on numbered lines)."""
    return Command("MSTAT", (str(int(index) % 256),))


ITEM_STATES = {
    "Q": "queued",  # not started
    "R": "running",  # started, not in position yet (a gripper action: the fingers not done)
    "D": "done",  # in position (the fingers done)
    "A": "aborted",  # dropped or stopped: it will not run (on)
    "U": "unknown",  # no item with this id since the last CLRBUF
}


@dataclass(frozen=True)
class ItemReport:
    """`MSTAT kk [S] ssssss aaaaaa ffffff`: queued item kk's state (None from a controller without
    ids: only the stamps say) and its start, arrival and end stamps (ms mod 2^24, NO_TIME: not yet,
    or never)."""

    item: int
    state: str | None
    started_ms: int
    arrived_ms: int
    finished_ms: int

    @property
    def stamps(self) -> tuple[int, int, int]:
        return self.started_ms, self.arrived_ms, self.finished_ms

    @property
    def final(self) -> bool:
        """Nothing about it will change: over with its stamps, dropped, or never queued."""
        if self.state is not None:
            return self.state in ("D", "A", "U")
        return self.started_ms == NO_TIME or NO_TIME not in self.stamps


def parse_mstat(text: str) -> ItemReport | None:
    """An MSTAT reply (with its state letter or without), None when the line is not one."""
    parts = text.split()
    if len(parts) not in (5, 6) or parts[0] != "MSTAT":
        return None
    state = parts[2] if len(parts) == 6 else None
    if state is not None and state not in ITEM_STATES:
        return None
    try:
        kk, started, arrived, finished = (int(x, 16) for x in (parts[1], *parts[-3:]))
    except ValueError:
        return None
    return ItemReport(kk, state, started, arrived, finished)


def byte_budget(baud: int, rate_hz: float) -> dict[str, float]:
    """Serial bytes per tick at 8N1 (10 bits a byte) against a stream frame each way."""
    bytes_s = baud / 10.0
    per_tick = bytes_s / rate_hz
    return {
        "bytes_per_s": bytes_s,
        "bytes_per_tick": per_tick,
        "uplink_load": SETPOINT_BYTES / per_tick,
        "downlink_load": STATE_BYTES / per_tick,
    }


def max_stream_rate_hz(baud: int, utilisation: float = 0.8) -> float:
    """The highest setpoint rate whose state replies fill at most `utilisation` of the line."""
    return baud / 10.0 * utilisation / STATE_BYTES


def max_poll_rate_hz(baud: int, utilisation: float = 0.5) -> float:
    """Program mode: the highest poll rate whose answers fill at most `utilisation` of the
    downlink (the rest carries the replies to the upload)."""
    return baud / 10.0 * utilisation / PROGRAM_STATE_BYTES
