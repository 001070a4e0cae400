"""The simulated MK2 controller's serial side: the protocol of mk2spec/protocol.py on top of the
same physics model the in-process simulation uses (mk2spec.model.Mk2Model, one model).

Two ways to move: stream mode (a setpoint frame every period, applied one period late) and
program mode (position vectors uploaded with DIMP/SETPV, motions queued with MOVES and run by
the controller itself, firmware_sim.program; the host polls with Q).

Pure with respect to I/O: bytes and the time go in (`receive`, `tick`), bytes come out
(`take_output`). The transports (a pseudo-terminal, TCP) are in firmware_sim.serve.
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_sim.program import MotionQueue, item_state
from firmware_sim.record_ring import RecordRing
from firmware_sim.replies import ReplyLog
from firmware_sim.stream import SlotSchedule, StreamInterpolator
from mk2spec import buffered_stream as bs
from mk2spec import protocol as wire
from mk2spec import tagged
from mk2spec.model import FAULT_WATCHDOG, Mk2Model, SimParams
from mk2spec.robot.profile import RobotProfile
from mk2spec.spline import RATE_MARGIN, StreamedSplineMotion, hermite_sample, peak_rates

MAX_VECTOR_POINTS = 1000
START_TOLERANCE_COUNTS = 10  # a motion's first point vs where the arm will be when it starts
_INDEXED = re.compile(r"\A([A-Z][A-Z0-9_]*)\[(\d+)\]\Z")

FIRMWARE_VERSION = "MK2 controller, firmware_sim 1.1 (pickd) lines 1 2"  # mk2spec.tagged


def _split_item_id(args: tuple[str, ...]) -> tuple[tuple[str, ...], int | None, str | None]:
    """A queued item's trailing `ID kk` (the host's id for it, 2 hex digits): the other arguments,
    the id (None: not given), and the problem with it."""
    if len(args) < 2 or args[-2].upper() != "ID":
        return args, None, None
    if not re.fullmatch(r"[0-9A-Fa-f]{2}", args[-1]):
        return args, None, f"BAD ID {args[-1]} (2 hex digits)"
    return args[:-2], int(args[-1], 16), None


def _ms(t_s: float | None) -> int:
    """A controller time on the wire: ms mod 2^24, NO_TIME for none."""
    return wire.NO_TIME if t_s is None else int(round(t_s * 1000)) % wire.MS_WRAP


@dataclass
class LinkFaults:
    """Fault injection on the controller's side of the link."""

    corrupt_fraction: float = 0.0  # of output frames, one byte flipped
    corrupt_input_fraction: float = 0.0  # of the host's lines, one byte flipped on the way in
    drop_fraction: float = 0.0  # of output frames, not sent
    delay_s: float = 0.0  # added to every reply
    silent_after_s: float | None = None  # stop answering this long after the stream started
    seed: int = 0
    join_line: str | None = None  # the first host line containing this loses its CR (joins the next)
    corrupt_line: str | None = None  # the first host line containing this gets a byte flipped
    corrupt_frame: int | None = None  # the output frame of this number (from 1) gets a byte flipped
    drop_input_fraction: float = 0.0  # of the host's lines, lost on the way in (never read)
    noisy_replies: bool = False  # numbered reply lines (checksummed) take the frames' corruption and drops too
    mute_line: str | None = None  # the first numbered host line containing this runs, but no answer to it ever goes out
    rng: random.Random = field(init=False)
    frames_out: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)


@dataclass
class LinkCounters:
    frames: int = 0
    bad_frames: int = 0
    sequence_gaps: int = 0
    commands: int = 0
    untagged_refused: int = 0  # numbered lines: a command line without its number (never executed)


class Mk2Controller:
    def __init__(
        self,
        profile: RobotProfile,
        params: SimParams = SimParams(),
        faults: LinkFaults | None = None,
        host_timeout_s: float = wire.HOST_WATCHDOG_S,
    ):
        self.profile = profile
        self.host_timeout_s = host_timeout_s  # program mode: host silent this long while moving -> stop
        self.model = Mk2Model(profile, params)
        self.model.reference_source = self._program_reference
        self.faults = faults or LinkFaults()
        self.counters = LinkCounters()
        self.mode = "program"
        self.echo = True
        self.checksum_required = False  # CHECKSUM ON: refuse program-mode lines without a valid *HH
        self.servo = True
        self.homed = False
        self.stream: StreamInterpolator | None = None
        self.ring: RecordRing | None = None  # the buffered stream's records (STREAM rate BUFFER n)
        self._slip_reported = 0  # the start's gate: the slip the last D frame said (ticks)
        self.last_seq: int | None = None
        self.stream_started_s: float | None = None
        self._out: list[tuple[float, bytes]] = []  # (release time, bytes)
        self._splitter = wire.LineSplitter()
        self._t0: float | None = None
        self.slots: SlotSchedule | None = None
        self.vectors: dict[str, np.ndarray] = {}  # name -> (n, axes) counts, NaN where not set
        # name -> per point: set since the vector's last MOVES (what a streamed MOVES may run on)
        self.fresh: dict[str, np.ndarray] = {}
        self.queue = MotionQueue(self.model.gripper)
        self.streams: dict[str, tuple[int, object]] = {}  # vector -> (first point, its streamed motion)
        self.arrival_band_counts = np.zeros(profile.dof)
        self._last_host_s: float | None = None
        self.report_period_s: float | None = None  # REPORT: a P frame this often, unasked (program mode)
        self._next_report_s = 0.0
        self._held_line: bytes | None = None  # LinkFaults.join_line: awaiting the line it joins
        self._muted: tuple[int, bytes] | None = None  # LinkFaults.mute_line: the number and line never answered
        self.line_version = 1  # LINES 2: numbered lines and replies (mk2spec.tagged)
        self.replies = ReplyLog()
        self._answering: int | None = None  # numbered lines: the number of the line being answered
        self._answer: list[str] = []

    # --- time ----------------------------------------------------------------------------------
    @property
    def clock_origin_s(self) -> float | None:
        """The host clock's time of the model's t = 0 (None before the first tick)."""
        return self._t0

    def _model_time(self, now_s: float) -> float:
        if self._t0 is None:
            self._t0 = now_s
        return now_s - self._t0

    def tick(self, now_s: float) -> None:
        """Advance the physics to now (the controller's own 1 kHz loop; never backwards); in
        program mode, watch the host while motions run."""
        t = self._model_time(now_s)
        self.model.advance_to(t)
        if (
            self.mode == "program"
            and self.queue.pending
            and self._last_host_s is not None
            and now_s - self._last_host_s > self.host_timeout_s
        ):
            self.model.start_protective_stop(FAULT_WATCHDOG)  # the host is gone: stop on the line, latch
            self.queue.abort()
        if self.report_period_s is not None and (
            self._last_host_s is None or now_s - self._last_host_s > self.host_timeout_s
        ):
            self.report_period_s = None  # reports last while the host speaks (a terminal after it stays quiet)
        if self.report_period_s is not None and self.mode == "program" and now_s >= self._next_report_s:
            self._next_report_s = max(self._next_report_s + self.report_period_s, now_s)
            self._poll(now_s)

    def _program_reference(self, t: float):
        """The motion queue's reference at controller time t: the model asks at every step."""
        m = self.model
        if self.mode != "program":
            return None
        if m.protective_stop or m.faults:
            self.queue.abort()
            return None
        current = self.queue.current
        in_pos = current is not None and m.in_position_at(current.end_rad)
        ref = self.queue.reference(t, m.counts * m.rad_per_count, in_pos, self.arrival_band_counts * m.rad_per_count)
        if self.queue.late is not None or self.queue.ran_out:
            # A streamed motion reached the end of the points it holds: stop (synchronised, along
            # the direction of motion, as for the host watchdog) and latch LATE POINT. A stop on
            # its path (A) that got there: the rest of the stop the same way, no fault.
            m.start_protective_stop(wire.FAULT_LATE_POINT if self.queue.late is not None else None)
            self.queue.late, self.queue.ran_out = None, False
            self.queue.abort()
            return None
        return ref

    def _stamp(self, now_s: float) -> float:
        return self._model_time(now_s)

    # --- output --------------------------------------------------------------------------------
    def _emit(self, now_s: float, data: bytes, frame: bool = False) -> None:
        f = self.faults
        if (
            f.silent_after_s is not None
            and self.stream_started_s is not None
            and now_s - self.stream_started_s > f.silent_after_s
        ):
            return
        if frame and f.drop_fraction and f.rng.random() < f.drop_fraction:
            return
        f.frames_out += frame
        if frame and (f.frames_out == f.corrupt_frame or (f.corrupt_fraction and f.rng.random() < f.corrupt_fraction)):
            i = f.rng.randrange(1, len(data) - 5)
            data = data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :]
        self._out.append((now_s + f.delay_s, data))

    def _reply(self, now_s: float, *lines: str) -> None:
        if self._answering is not None:
            self._answer.extend(lines)
            self._emit_answer(now_s, self._answering, lines)
            return
        for line in lines:
            self._emit(now_s, line.encode("ascii") + b"\r\n")
        self._emit(now_s, b">\r\n")

    def _emit_answer(self, now_s: float, seq: int, lines: tuple[str, ...]) -> None:
        """A numbered answer: checksummed lines (as noisy as a frame, if told; none for the line
        LinkFaults.mute_line picked, however often it is sent again)."""
        if self._muted is not None and self._muted[0] == seq:
            return
        for data in tagged.tag_answer(seq, lines):
            self._emit(now_s, data, frame=self.faults.noisy_replies)

    def _tagged_line(self, line: bytes, now_s: float) -> None:
        """A numbered line, executed once; sent again, answered from the reply log."""
        seq, body = tagged.split_tagged_line(line)
        if body is None:
            self.counters.bad_frames += 1  # never executed, never remembered: sent again, it runs
            if seq is not None:
                self._answering = seq
                self._reply(now_s, "*** BAD CHECKSUM")
                self._answering = None
            return
        again = self.replies.replay(seq, body)
        f = self.faults
        if self._muted is not None and self._muted[0] == seq and self._muted[1] != body:
            self._muted = None  # the number is another line's now
        if f.mute_line and f.mute_line.encode() in body:
            f.mute_line, self._muted = None, (seq, body)
        self._answering, self._answer = seq, []
        try:
            if again is not None:
                self._reply(now_s, *again)
                return
            msg = wire.parse_host_line(body)
            if isinstance(msg, (wire.Command, wire.Poll)):
                msg = replace(msg, checked=True)  # the tag's checksum held
            self._command(msg, line, now_s)
            self.replies.remember(seq, body, tuple(self._answer))
        finally:
            self._answering = None

    def take_output(self, now_s: float) -> bytes:
        """The bytes due by now, in order."""
        due = [d for t, d in self._out if t <= now_s]
        self._out = [(t, d) for t, d in self._out if t > now_s]
        return b"".join(due)

    # --- input ---------------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        self.tick(now_s)
        f = self.faults
        for line in self._splitter.feed(data):
            if f.drop_input_fraction and f.rng.random() < f.drop_input_fraction:
                continue  # lost on the way in: never read (nor heard by the host watchdog)
            self._last_host_s = now_s
            if self._held_line is not None:  # the line whose CR the noise took, and this one: one line
                line, self._held_line = self._held_line + b"\x0c" + line, None
            elif f.join_line and f.join_line.encode() in line:
                f.join_line, self._held_line = None, line
                continue
            if f.corrupt_line and f.corrupt_line.encode() in line:
                i = 5 if line[:1] == b"#" else 1  # in the command, not a numbered line's tag
                f.corrupt_line, line = None, line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1 :]
            elif f.corrupt_input_fraction and f.rng.random() < f.corrupt_input_fraction:
                i = f.rng.randrange(len(line))
                line = line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1 :]
            self._line(line, now_s)

    def _counts(self) -> tuple[int, ...]:
        return tuple(int(c) for c in self.model.counts)

    def _status(self) -> tuple[int, int]:
        st = self.model.state()
        bits = (wire.ST_SERVO_ON if self.servo else 0) | (wire.ST_HOMED if self.homed else 0)
        bits |= (wire.ST_MOVING if st.moving else 0) | (wire.ST_IN_POSITION if st.in_position else 0)
        bits |= wire.ST_PROTECTIVE_STOP if st.protective_stop else 0
        bits |= wire.ST_HALT if self.model.halting else 0
        code = 0
        if st.faults:
            bits |= wire.ST_FAULT
            code = wire.FAULT_CODES.get(st.faults[0], 5)
        return bits, code

    def _line(self, line: bytes, now_s: float) -> None:
        if self.mode == "stream" and self.ring is not None:
            msg = bs.parse_buffered_host_line(line)
            if msg is not None:
                self._buffered_line(msg, now_s)
                return
        if self.line_version == 2 and line[:1] == b"#":
            if self.mode == "program":
                self._tagged_line(line, now_s)
                return
            seq, body = tagged.split_tagged_line(line)
            again = self.replies.replay(seq, body) if body is not None else None
            if again is not None:  # the STREAM line again (its answer lost): streaming, answered from the log
                self._emit_answer(now_s, seq, again)
                return
        msg = wire.parse_host_line(line)
        if self.mode == "stream":
            self._stream_line(msg, now_s)
        elif isinstance(msg, wire.Garbled) and msg.bad_checksum:
            self._command(msg, line, now_s)  # garbled on the way in: BAD CHECKSUM, whatever it was meant to be
        elif self.line_version == 2 and not isinstance(msg, wire.Poll) and getattr(msg, "verb", None) != "LINES":
            # (LINES goes untagged too: a host that (re)connects chooses the version first)
            self.counters.untagged_refused += 1  # the host's numbering is on: this line is none of it
            self._reply(now_s, "*** SEQUENCE REQUIRED")
        else:
            self._command(msg, line, now_s)

    def _buffered_line(self, msg, now_s: float) -> None:
        """The buffered stream (mk2spec.buffered_stream): records staged, committed at the next tick
        frame, which locks the controller's clock and asks for the state sampled at its tick."""
        ring, m = self.ring, self.model
        t = self._model_time(now_s)
        if isinstance(msg, bs.RecordFrame):
            self.counters.frames += 1
            for axis, c in enumerate(msg.counts):
                ring.stage(axis, msg.tick, c)
            return
        if isinstance(msg, wire.Garbled):
            self.counters.bad_frames += 1  # never executed; the host sends its window again
            self._emit(now_s, wire.Nak(self.last_seq if self.last_seq is not None else 0).encode(), frame=True)
            return
        self.counters.frames += 1
        if isinstance(msg, bs.HaltFrame):  # the host's stop: the brake along the rows held, no fault
            m.halt_on_path(ring.halt_time(msg.tick, t))
            return
        if self.last_seq is not None and (msg.tick - self.last_seq) & 0xFF > 1:
            self.counters.sequence_gaps += 1
        self.last_seq = msg.tick
        tick = ring.clock.on_tick(msg.tick, t)
        if ring.through_halt(m, t - m.buffer.slip_s) and self.servo:
            ring.commit(t, m.write_rows, m.buffer if m.buffered and m.buffer.start_need_s else None)
        lag = max(0.0, t - ring.clock.time_of(tick))  # read late (this process not scheduled): the tick's sample
        counts = tuple(int(c) for c in m.counts_at(m.t - lag))
        bits, code = self._status()
        state = bs.BufferedState(msg.tick, counts, bits, code, m.gripper.code, ring.fill_records(t - m.buffer.slip_s))
        # The slip before the state it applies to: the host reads the state against the row it ran.
        slip = m.buffer.slip_steps if m.buffered else 0
        if slip != self._slip_reported or slip and msg.tick % bs.SLIP_REPORT_TICKS == 0:
            self._emit(now_s, bs.SlipFrame(msg.tick, slip).encode(), frame=True)
            self._slip_reported = slip
        self._emit(now_s, state.encode(), frame=True)

    def _stream_line(self, msg, now_s: float) -> None:
        if isinstance(msg, wire.ExitStream):
            self.mode, self.stream, self.ring = "program", None, None
            self.model.set_setpoint(self.model.counts * self.model.rad_per_count, stamp_s=self._model_time(now_s))
            self._reply(now_s, "Done.")
            return
        if isinstance(msg, wire.GripperFrame):
            self.model.gripper.command(msg.close, self.model.t)  # the state frames report it
            return
        if not isinstance(msg, wire.SetpointFrame):
            self.counters.bad_frames += 1  # never executed: answered with the last good sequence
            self._emit(now_s, wire.Nak(self.last_seq if self.last_seq is not None else 0).encode(), frame=True)
            return
        self.counters.frames += 1
        # Sequence numbers count the host's ticks: a gap is ticks the host skipped, so the samples
        # are that many periods apart; the same number again is a repeat, not applied twice.
        gap = 1 if self.last_seq is None else (msg.seq - self.last_seq) & 0xFF
        if gap > 1:
            self.counters.sequence_gaps += 1
        if gap:
            self.last_seq = msg.seq
            q = np.array(msg.counts, dtype=float) * self.model.rad_per_count
            p, v, a = self.stream.push(q, gap)
            applies = self.slots.applies_at(now_s, gap)
            if self.servo:
                self.model.set_setpoint(p, v, a, stamp_s=self._model_time(applies))
        bits, code = self._status()
        gripper = self.model.gripper.code
        self._emit(now_s, wire.StateFrame(msg.seq, self._counts(), bits, code, gripper).encode(), frame=True)

    def _command(self, msg, raw: bytes, now_s: float) -> None:
        if isinstance(msg, wire.Poll) and (msg.checked or not self.checksum_required):
            self._poll(now_s)  # answered with a frame only: no echo, no prompt
            return
        self.counters.commands += 1
        if self.echo:
            self._emit(now_s, raw + b"\r\n")
        if isinstance(msg, wire.Garbled) and msg.bad_checksum:
            self.counters.bad_frames += 1  # never executed
            self._reply(now_s, "*** BAD CHECKSUM")
            return
        if not isinstance(msg, (wire.Command, wire.Poll)):
            self._reply(now_s, "*** SYNTAX ERROR")
            return
        if self.checksum_required and not msg.checked:
            self.counters.bad_frames += 1
            self._reply(now_s, "*** CHECKSUM REQUIRED")
            return
        if isinstance(msg, wire.Poll):  # answered with a frame only: no echo, no prompt
            self._poll(now_s)
            return
        verb, args = msg.verb, msg.args
        if verb == "NOECHO":
            self.echo = False
            self._reply(now_s, "Done.")
        elif verb == "ECHO":
            self.echo = True
            self._reply(now_s, "Done.")
        elif verb == "CHECKSUM" and args[:1] in (("ON",), ("OFF",)):
            self.checksum_required = args[0] == "ON"
            self._reply(now_s, "Done.")
        elif verb == "VER":
            self._reply(now_s, FIRMWARE_VERSION)
        elif verb == "LINES" and args in (("1",), ("2",)):
            self.line_version = int(args[0])
            self.replies.clear()  # a new numbering: what was answered before is no line of it
            self._reply(now_s, "Done.")
        elif verb == "STAT":
            bits, code = self._status()
            self._reply(now_s, f"STAT {bits:02X} {code:02X} {wire.FAULTS.get(code) or 'NONE'}")
        elif verb in ("CON", "COFF"):
            self.servo = verb == "CON"
            self._reply(now_s, "Done.")
        elif verb in ("OPEN", "CLOSE"):  # the gripper: it moves on its own, the polls report it
            self.model.gripper.command(verb == "CLOSE", self.model.t)
            self._reply(now_s, "Done.")
        elif verb == "QGRIP":  # a gripper action queued after the motions (firmware_sim.program)
            args, item_id, problem = _split_item_id(args)
            self._reply(now_s, *((f"*** {problem}",) if problem else self._qgrip(args, item_id)))
        elif verb == "REPORT":  # a P frame every period, unasked: the host's line stays free for its commands
            if len(args) != 1 or not args[0].isdigit() or not (int(args[0]) == 0 or 20 <= int(args[0]) <= 1000):
                self._reply(now_s, "*** SYNTAX: REPORT ms (20 to 1000, 0: off)")
                return
            period_ms = int(args[0])
            self.report_period_s = period_ms / 1000.0 if period_ms else None
            self._next_report_s = now_s
            self._reply(now_s, "Done.")
        elif verb == "HOSTWD":  # the host watchdog's patience (program mode, while motions are queued)
            ms = int(args[0]) if len(args) == 1 and args[0].isdigit() else None
            lo_ms, hi_ms = wire.HOST_WATCHDOG_MS
            if ms is None or not lo_ms <= ms <= hi_ms:
                self._reply(now_s, f"*** SYNTAX: HOSTWD ms ({lo_ms} to {hi_ms})")
                return
            self.host_timeout_s = ms / 1000.0
            self._reply(now_s, "Done.")
        elif verb == "MSTAT":  # a queued item's stamps, for a host whose polls missed them
            self._reply(now_s, *self._mstat(args, now_s))
        elif verb == "HOME":
            self.homed = True  # the simulated arm starts at its home marks
            self._reply(now_s, "Done.")
        elif verb == "LISTPV" and args[:1] == ("POSITION",):
            self._reply(now_s, " ".join(f"{i + 1}:{c}" for i, c in enumerate(self._counts())))
        elif verb == "A":  # abort: stop on the running motion's path, drop the rest; no fault latched
            t = self._model_time(now_s)
            if not self.queue.stop_on_path(t, self.profile.acceleration_max_rad_s2) and self.model.state().moving:
                self.model.start_protective_stop(None)  # settling: stop where it is
            self._reply(now_s, "Done.")
        elif verb == "CLRBUF":
            self.queue.clear()
            # a streamed motion dropped before it started takes no more points
            self.streams = {k: v for k, v in self.streams.items() if any(v[1] is m for m in self.queue.motions)}
            self._reply(now_s, "Done.")
        elif verb == "MOVES":
            args, item_id, problem = _split_item_id(args)
            problem = problem or self._moves(args, item_id)
            self._reply(now_s, f"*** {problem}" if problem else "Done.")
        elif verb in ("DIMP", "SETPV", "ARRIVAL"):
            problem = getattr(self, f"_{verb.lower()}")(args)
            self._reply(now_s, f"*** {problem}" if problem else "Done.")
        elif verb == "RESET":
            if self.model.reset():
                self._reply(now_s, "Done.")
            else:
                self._reply(now_s, "*** ARM MOVING: RESET REFUSED")
        elif verb == "STREAM":
            try:
                rate = float(args[0])
                if not 1.0 <= rate <= 2000.0:
                    raise ValueError
            except (IndexError, ValueError):
                self._reply(now_s, "*** BAD RATE (1 to 2000 Hz)")
                return
            if not self.homed:
                self._reply(now_s, "*** NOT HOMED")
                return
            self.ring = None
            self.model.buffer.start_need_s = 0.0
            if len(args) >= 3 and args[1].upper() == "BUFFER":
                ticks = int(args[2]) if args[2].isdigit() else 0
                if not 1 <= ticks <= 16 or bs.TICK_MODULUS % ticks:
                    self._reply(now_s, "*** BAD BUFFER (records every 1 to 16 ticks, dividing 256)")
                    return
                gate = args[4] if len(args) >= 5 and args[3].upper() == "START" else "0"
                if not gate.isdigit() or int(gate) > bs.TICK_MODULUS - bs.RECORD_BEHIND_TICKS:
                    self._reply(now_s, f"*** BAD START (0 to {bs.TICK_MODULUS - bs.RECORD_BEHIND_TICKS} ticks)")
                    return
                m = self.model
                self.ring = RecordRing(
                    m.profile.dof, 1.0 / rate, ticks, m.rad_per_count, bs.TICK_MODULUS, 0, bs.RECORD_BEHIND_TICKS
                )
                self.ring.enabled = [True] * m.profile.dof
                m.buffer.start_need_s = int(gate) / rate  # the start's gate (mk2spec.row_buffer)
                self._slip_reported = 0
                m.set_setpoint(m.counts * m.rad_per_count, stamp_s=self._model_time(now_s))  # hold until rows come
            self.stream = StreamInterpolator(1.0 / rate)
            self.mode, self.last_seq, self.stream_started_s = "stream", None, now_s
            self.slots = SlotSchedule(1.0 / rate)
            self._reply(now_s, "Done.")
        else:
            self._reply(now_s, f"*** UNKNOWN COMMAND {verb}")

    # --- program mode --------------------------------------------------------------------------
    def _poll(self, now_s: float) -> None:
        t = self._model_time(now_s)
        m = self.queue.last
        bits, code = self._status()
        self._emit(
            now_s,
            wire.ProgramState(
                m.wire_id if m else 0,
                _ms(t),
                _ms(m.started_s if m else None),
                _ms(m.arrived_s if m else None),
                self._counts(),
                bits,
                code,
                self.model.gripper.code,
                _ms(self.model.gripper.changed_s),
            ).encode(),
            frame=True,
        )

    def _qgrip(self, args, item_id: int | None = None) -> tuple[str, ...]:
        if args not in (("CLOSE",), ("OPEN",)):
            return ("*** SYNTAX: QGRIP CLOSE or QGRIP OPEN [ID kk]",)
        if self.model.gripper.state == "fault":
            return (f"*** GRIPPER FAULT ({self.model.gripper.fault}): RESET FIRST",)
        if self.model.faults:
            return (f"*** {self.model.faults[0]}: FAULT LATCHED, RESET FIRST",)
        if self.queue.halted:
            return ("*** QUEUE HALTED: CLRBUF FIRST",)
        if self.queue.end_of_queue_rad is None:
            self.queue.hold_rad = self.model.counts * self.model.rad_per_count
        self.queue.append_grip(args[0] == "CLOSE", item_id)
        return ("Done.",)

    def _mstat(self, args, now_s: float) -> tuple[str, ...]:
        """`MSTAT k` -> `MSTAT kk ssssss aaaaaa ffffff`: item k's start, arrival and end (in position;
        a gripper action: the fingers done), ms mod 2^24, FFFFFF: not yet or dropped; k mod 256 as
        the poll's kk. On numbered lines with its state letter after kk (`MSTAT kk S ...`, S one of
        mk2spec.protocol.ITEM_STATES) and k the host's id for it where it gave one."""
        if len(args) != 1 or not args[0].isdigit():
            return ("*** SYNTAX: MSTAT index",)
        k = int(args[0]) % 256
        item = self.queue.item(k)  # None: never queued since CLRBUF, as good as dropped
        started, arrived, ended = (
            (None, None, None) if item is None else (item.started_s, item.arrived_s, item.in_position_s)
        )
        state = f" {item_state(item)}" if self.line_version == 2 else ""
        return (f"MSTAT {k:02X}{state} {_ms(started):06X} {_ms(arrived):06X} {_ms(ended):06X}",)

    def _dimp(self, args) -> str | None:
        if len(args) != 2 or not re.fullmatch(r"[A-Z][A-Z0-9_]*", args[0].upper()) or not args[1].isdigit():
            return "SYNTAX: DIMP name points"
        n = int(args[1])
        if not 2 <= n <= MAX_VECTOR_POINTS:
            return f"BAD VECTOR SIZE {n} (2 to {MAX_VECTOR_POINTS})"
        self.vectors[args[0].upper()] = np.full((n, self.profile.dof), np.nan)
        self.fresh[args[0].upper()] = np.zeros(n, dtype=bool)
        self.streams.pop(args[0].upper(), None)  # a new vector: a streamed motion keeps the points it took
        return None

    def _setpv(self, args) -> str | None:
        match = _INDEXED.match(args[0].upper()) if args else None
        if match is None or len(args) != 1 + self.profile.dof:
            return f"SYNTAX: SETPV name[i] and {self.profile.dof} axis counts"
        name, i = match.group(1), int(match.group(2))
        vec = self.vectors.get(name)
        if vec is None:
            return f"UNDEFINED VECTOR {name}"
        if not 1 <= i <= len(vec):
            return f"INDEX {i} OUT OF RANGE 1..{len(vec)} OF {name}"
        try:
            counts = np.array([int(a) for a in args[1:]], dtype=float)
        except ValueError:
            return f"BAD COUNTS {' '.join(args[1:])}"
        problems = self.profile.limit_violations(counts * self.model.rad_per_count, f"{name}[{i}]")
        if problems:
            return f"AXIS LIMIT: {problems[0]}"
        first, motion = self.streams.get(name, (0, None))
        if motion is not None and not motion.finished and first <= i < first + len(motion.spline.points_rad):
            problem = self._stream_point(name, i, counts, first, motion)
            vec[i - 1] = vec[i - 1] if problem else counts
            return problem  # taken by the motion: not fresh for the next one
        vec[i - 1] = counts
        self.fresh[name][i - 1] = True
        return None

    def _stream_point(self, name: str, i: int, counts: np.ndarray, first: int, motion) -> str | None:
        """A point of a streamed motion (MOVES ... STREAM): taken unless the spline is past it; the
        stretch of spline it completes is checked as MOVES checks a whole motion (TOO FAST), and
        refused, it and the points after it are not taken (the motion then runs late)."""
        spline, rpc = motion.spline, self.model.rad_per_count
        if i - first < spline.held:
            return f"POINT {name}[{i}] IN USE BY A RUNNING MOTION"
        before, t0 = spline.held, spline.defined_until_s
        spline.put(i - first, counts * rpc)
        if spline.held == before:
            return None
        t1 = spline.defined_until_s
        tau = np.linspace(t0, t1, max(2, int(8 * (t1 - t0) / spline.h_s) + 1))
        _, vel, _ = hermite_sample(spline.points_rad, spline.tangents, spline.h_s, tau)
        pts = spline.points_rad[max(0, before - 3) : spline.held]
        problem = self._too_fast(
            np.abs(vel).max(axis=0), np.abs(np.diff(pts, 2, axis=0)).max(axis=0) / spline.h_s**2, spline.h_s
        )
        if problem:
            spline.take_back(before)
            return problem
        if spline.complete:
            del self.streams[name]
        return None

    def _arrival(self, args) -> str | None:
        try:
            band = np.array([int(a) for a in args], dtype=float)
        except ValueError:
            band = np.array([])
        if band.shape != (self.profile.dof,) or np.any(band < 0):
            return f"SYNTAX: ARRIVAL and {self.profile.dof} counts >= 0"
        self.arrival_band_counts = band
        return None

    def _moves(self, args, item_id: int | None = None) -> str | None:
        streamed = len(args) == 5 and args[4].upper() == "STREAM"
        if (len(args) != 4 and not streamed) or not all(a.isdigit() for a in args[1:4]):
            return "SYNTAX: MOVES name first last duration_ms [STREAM] [ID kk]"
        name = args[0].upper()
        first, last, duration_ms = (int(a) for a in args[1:4])
        vec = self.vectors.get(name)
        if vec is None:
            return f"UNDEFINED VECTOR {name}"
        if not 1 <= first < last <= len(vec):
            return f"BAD RANGE {first}..{last} OF {name} (1..{len(vec)}, at least two points)"
        if duration_ms < 1:
            return "BAD DURATION"
        pts = vec[first - 1 : last]
        if streamed:  # its points: those set since the vector's last MOVES (the others are stale)
            pts = np.where(self.fresh[name][first - 1 : last, None], pts, np.nan)
        unset = np.nonzero(np.isnan(pts[:, 0]))[0]
        if streamed and (unset.size and unset[0] < 3):
            return (
                f"POINT {name}[{first + int(unset[0])}] NOT SET SINCE THE LAST MOVES "
                "(a streamed motion needs its first 3)"
            )
        if unset.size and not streamed:
            return f"POINT {name}[{first + int(unset[0])}] NOT SET"
        if not self.servo:
            return "CONTROL DISABLED"
        if not self.homed:
            return "NOT HOMED"
        if self.model.faults:
            return f"{self.model.faults[0]}: FAULT LATCHED, RESET FIRST"
        if self.queue.halted:
            return "QUEUE HALTED: CLRBUF FIRST"
        rpc = self.model.rad_per_count
        start = self.queue.end_of_queue_rad if self.queue.pending else None
        start_counts = self.model.counts if start is None else np.round(start / rpc)
        off = np.abs(pts[0] - start_counts)
        if np.any(off > START_TOLERANCE_COUNTS):
            i = int(np.argmax(off))
            return (
                f"NOT AT START: axis {i + 1} is {int(off[i])} counts from {name}[{first}] "
                f"({START_TOLERANCE_COUNTS} allowed)"
            )
        h = duration_ms / 1000.0 / (len(pts) - 1)
        if streamed:  # the points after the ones held come while it runs
            spline = StreamedSplineMotion(pts * rpc, duration_ms / 1000.0)
            held = spline.held
            tau = np.linspace(0.0, spline.defined_until_s, 8 * max(held - 2, 1) + 1)
            # The last instant as the end of the segment before it: at the start of the next
            # one the velocity takes 0 x the tangent of a point not yet there, NaN (a streamed
            # MOVES was refused "TOO FAST: ... needs nan deg/s" under the soak's noise).
            tau[-1] = np.nextafter(tau[-1], 0.0)
            _, vel, _ = hermite_sample(spline.points_rad, spline.tangents, h, tau)
            vel = np.abs(vel).max(axis=0)
            acc = np.abs(np.diff(pts[:held] * rpc, 2, axis=0)).max(axis=0) / (h * h)
        else:
            spline = None
            vel, acc = peak_rates(pts * rpc, h)
        problem = self._too_fast(vel, acc, h)
        if problem:
            return problem
        if self.queue.hold_rad is None and not self.queue.pending:
            self.queue.hold_rad = self.model.counts * rpc
        motion = self.queue.append(pts * rpc, duration_ms / 1000.0, spline, item_id)
        self.fresh[name][first - 1 : last] = False  # used: the next streamed MOVES needs them set again
        if streamed and not spline.complete:
            self.streams[name] = (first, motion)
        return None

    def _too_fast(self, vel: np.ndarray, acc: np.ndarray, h_s: float) -> str | None:
        """MOVES' rate check: the spline's peak velocity and the points' second differences / h^2
        within RATE_MARGIN of the profile's bounds (acc with the slack of count rounding)."""
        p = self.profile
        slack_acc = 4 * self.model.rad_per_count / (h_s * h_s)  # count rounding in a second difference
        for i in range(p.dof):
            too_fast = vel[i] > RATE_MARGIN * p.velocity_max_rad_s[i]
            if too_fast or acc[i] > RATE_MARGIN * p.acceleration_max_rad_s2[i] + slack_acc[i]:
                return (
                    f"TOO FAST: axis {i + 1} needs {math.degrees(vel[i]):.1f} deg/s and "
                    f"{math.degrees(acc[i]):.0f} deg/s2 (limits {math.degrees(p.velocity_max_rad_s[i]):.1f}, "
                    f"{math.degrees(p.acceleration_max_rad_s2[i]):.0f})"
                )
        return None

    def describe(self) -> str:
        c = self.counters
        return f"frames {c.frames}, bad {c.bad_frames}, gaps {c.sequence_gaps}, commands {c.commands}"
