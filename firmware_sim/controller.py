"""The simulated MK2 controller's serial side: the protocol of hal/mk2/protocol.py on top of the
same physics model the in-process simulation uses (firmware_sim.model.Mk2Model, one model).

Pure with respect to I/O: bytes and the time go in (`receive`, `tick`), bytes come out
(`take_output`). The transports (a pseudo-terminal, TCP) are in firmware_sim.serve.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import numpy as np

from daemon.robot.profile import RobotProfile
from firmware_sim.model import Mk2Model, SimParams
from firmware_sim.stream import StreamInterpolator
from hal.mk2 import protocol as wire

FIRMWARE_VERSION = "MK2 controller, firmware_sim 1.0 (pickd)"


@dataclass
class LinkFaults:
    """Fault injection on the controller's side of the link."""

    corrupt_fraction: float = 0.0  # of output frames, one byte flipped
    drop_fraction: float = 0.0  # of output frames, not sent
    delay_s: float = 0.0  # added to every reply
    silent_after_s: float | None = None  # stop answering this long after the stream started
    seed: int = 0
    rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)


@dataclass
class LinkCounters:
    frames: int = 0
    bad_frames: int = 0
    sequence_gaps: int = 0
    commands: int = 0


class Mk2Controller:
    def __init__(self, profile: RobotProfile, params: SimParams = SimParams(), faults: LinkFaults | None = None):
        self.profile = profile
        self.model = Mk2Model(profile, params)
        self.faults = faults or LinkFaults()
        self.counters = LinkCounters()
        self.mode = "program"
        self.echo = True
        self.servo = True
        self.homed = False
        self.stream: StreamInterpolator | None = None
        self.last_seq: int | None = None
        self.stream_started_s: float | None = None
        self._out: list[tuple[float, bytes]] = []  # (release time, bytes)
        self._splitter = wire.LineSplitter()
        self._t0: float | None = None
        self._schedule: float | None = None  # when the last stream setpoint applies

    # --- time ----------------------------------------------------------------------------------
    def _model_time(self, now_s: float) -> float:
        if self._t0 is None:
            self._t0 = now_s
        return now_s - self._t0

    def tick(self, now_s: float) -> None:
        """Advance the physics to now (the controller's own 1 kHz loop); never backwards."""
        self.model.advance_to(self._model_time(now_s))

    def _stamp(self, now_s: float) -> float:
        return self._model_time(now_s)

    # --- output --------------------------------------------------------------------------------
    def _emit(self, now_s: float, data: bytes, frame: bool = False) -> None:
        f = self.faults
        if f.silent_after_s is not None and self.stream_started_s is not None \
                and now_s - self.stream_started_s > f.silent_after_s:
            return
        if frame and f.drop_fraction and f.rng.random() < f.drop_fraction:
            return
        if frame and f.corrupt_fraction and f.rng.random() < f.corrupt_fraction:
            i = f.rng.randrange(1, len(data) - 5)
            data = data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1:]
        self._out.append((now_s + f.delay_s, data))

    def _reply(self, now_s: float, *lines: str) -> None:
        for line in lines:
            self._emit(now_s, line.encode("ascii") + b"\r\n")
        self._emit(now_s, b">\r\n")

    def take_output(self, now_s: float) -> bytes:
        """The bytes due by now, in order."""
        due = [d for t, d in self._out if t <= now_s]
        self._out = [(t, d) for t, d in self._out if t > now_s]
        return b"".join(due)

    # --- input ---------------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        self.tick(now_s)
        for line in self._splitter.feed(data):
            self._line(line, now_s)

    def _counts(self) -> tuple[int, ...]:
        return tuple(int(c) for c in self.model.counts)

    def _status(self) -> tuple[int, int]:
        st = self.model.state()
        bits = (wire.ST_SERVO_ON if self.servo else 0) | (wire.ST_HOMED if self.homed else 0)
        bits |= (wire.ST_MOVING if st.moving else 0) | (wire.ST_IN_POSITION if st.in_position else 0)
        bits |= wire.ST_PROTECTIVE_STOP if st.protective_stop else 0
        code = 0
        if st.faults:
            bits |= wire.ST_FAULT
            code = wire.FAULT_CODES.get(st.faults[0], 5)
        return bits, code

    def _line(self, line: bytes, now_s: float) -> None:
        msg = wire.parse_host_line(line)
        if self.mode == "stream":
            self._stream_line(msg, now_s)
        else:
            self._command(msg, line, now_s)

    def _stream_line(self, msg, now_s: float) -> None:
        if isinstance(msg, wire.ExitStream):
            self.mode, self.stream = "program", None
            self.model.set_setpoint(self.model.counts * self.model.rad_per_count, stamp_s=self._model_time(now_s))
            self._reply(now_s, "Done.")
            return
        if not isinstance(msg, wire.SetpointFrame):
            self.counters.bad_frames += 1  # never executed: answered with the last good sequence
            self._emit(now_s, wire.Nak(self.last_seq if self.last_seq is not None else 0).encode(), frame=True)
            return
        self.counters.frames += 1
        if self.last_seq is not None and msg.seq != (self.last_seq + 1) & 0xFF:
            self.counters.sequence_gaps += 1
        self.last_seq = msg.seq
        q = np.array(msg.counts, dtype=float) * self.model.rad_per_count
        p, v, a = self.stream.push(q)
        if self.servo:
            self.model.set_setpoint(p, v, a, stamp_s=self._model_time(self._slot(now_s)))
        bits, code = self._status()
        self._emit(now_s, wire.StateFrame(msg.seq, self._counts(), bits, code).encode(), frame=True)

    def _slot(self, arrived_s: float) -> float:
        """The time setpoint applies at: the stream's regular schedule, not its jittery arrival.

        Frames are applied every period T from the first one on (the interpolation buffer absorbs
        the host's and the line's jitter). The schedule never runs ahead of the arrivals: a frame
        that comes early pulls it back (else a late first frame would add its lateness to every
        setpoint's latency for the whole motion). When a frame arrives more than two periods late
        (the host stalled), the schedule restarts from that frame."""
        T = self.stream.period_s
        if self._schedule is None or arrived_s - (self._schedule + T) > 2 * T:
            self._schedule = arrived_s
        else:
            self._schedule = min(self._schedule + T, arrived_s)
        return self._schedule

    def _command(self, msg, raw: bytes, now_s: float) -> None:
        self.counters.commands += 1
        if self.echo:
            self._emit(now_s, raw + b"\r\n")
        if not isinstance(msg, wire.Command):
            self._reply(now_s, "*** SYNTAX ERROR")
            return
        verb, args = msg.verb, msg.args
        if verb == "NOECHO":
            self.echo = False
            self._reply(now_s, "Done.")
        elif verb == "ECHO":
            self.echo = True
            self._reply(now_s, "Done.")
        elif verb == "VER":
            self._reply(now_s, FIRMWARE_VERSION)
        elif verb == "STAT":
            bits, code = self._status()
            self._reply(now_s, f"STAT {bits:02X} {code:02X} {wire.FAULTS.get(code) or 'NONE'}")
        elif verb in ("CON", "COFF"):
            self.servo = verb == "CON"
            self._reply(now_s, "Done.")
        elif verb == "HOME":
            self.homed = True  # the simulated arm starts at its home marks
            self._reply(now_s, "Done.")
        elif verb == "LISTPV" and args[:1] == ("POSITION",):
            self._reply(now_s, " ".join(f"{i + 1}:{c}" for i, c in enumerate(self._counts())))
        elif verb == "A":
            self.model.start_protective_stop("HOST_ERROR")
            self._reply(now_s, "Done.")
        elif verb == "CLRBUF":
            self._reply(now_s, "Done.")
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
            self.stream = StreamInterpolator(1.0 / rate)
            self.mode, self.last_seq, self.stream_started_s = "stream", None, now_s
            self._schedule = None
            self._reply(now_s, "Done.")
        else:
            self._reply(now_s, f"*** UNKNOWN COMMAND {verb}")

    def describe(self) -> str:
        c = self.counters
        return f"frames {c.frames}, bad {c.bad_frames}, gaps {c.sequence_gaps}, commands {c.commands}"
