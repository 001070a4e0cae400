"""The MK2 serial driver (pyserial): the HAL backend "mk2", stream mode.

Set-up (program mode, ACL-style lines): NOECHO, VER (must name an MK2), STAT, CON, HOME when not
homed, then STREAM <rate>. Every tick `write` sends one checksummed setpoint frame and `read`
returns the newest state frame.

The line itself (the port, the reader thread, the input handed to the tick while streaming, the
writes) is hal/mk2/serial_link.py; this driver parses each line it hands over (mk2spec.protocol
never raises), counts every anomaly and hands command replies to the set-up code.

Faults, each detected, counted (`stats()`), reported through `on_event` and, when fatal, as a
HardwareError that makes the supervisor stop the motion: a controller fault or protective stop in
the state frames, no state frame within `reply_timeout_s`, the port vanishing (USB unplugged).
Bad checksums, garbled lines, NAKs and sequence gaps are counted and reported, never acted on.
After a link loss the reader reopens the port with back-off; the arm moves again only after
`recover()` (the supervisor's reset), which redoes the set-up and clears the controller's fault.
"""

from __future__ import annotations

import os
import queue
import threading
import time

import numpy as np

from hal.base import Hardware, HardwareError, JointCommand, JointState
from hal.link_events import LinkEvents
from hal.mk2.errors import ControllerRefused
from hal.mk2.gripper import Mk2Gripper
from hal.mk2.ordered_exchange import exchange_ordered
from hal.mk2.serial_link import SerialLink
from hal.mk2.tagged_exchange import exchange_tagged
from mk2spec import protocol as wire
from mk2spec import tagged

SETUP_ATTEMPTS = 3  # the set-up (and a recovery's), tried again whole when a line of it was lost or garbled


class Mk2SerialHardware(LinkEvents, Hardware):
    backend = "mk2"
    mode = "stream"

    def __init__(
        self,
        profile,
        url: str = "/dev/ttyUSB0",
        baud: int = 115200,
        mode: str = "stream",
        rate_hz: float = 200.0,
        reply_timeout_s: float = 0.1,
        command_timeout_s: float = 2.0,
        reconnect_max_s: float = 4.0,
        reader_priority: int = 49,
    ):
        super().__init__(profile)
        self._rpc = profile.rad_per_count  # rad per encoder count: computed once, used every tick
        self._rpc_list = self._rpc.tolist()
        if mode != self.mode:
            raise ValueError(f"hal.mk2.mode: {mode!r} is not {self.mode!r} (use hal.mk2.open_mk2)")
        if "://" not in url and not os.path.exists(url):
            raise ValueError(
                f"hal.mk2.url: serial device {url} does not exist (is the controller's USB adapter plugged in?)"
            )
        self.url, self.baud, self.rate_hz = url, baud, rate_hz
        self._check_rate()
        self.reader_priority = reader_priority
        self.reply_timeout_s, self.command_timeout_s = reply_timeout_s, command_timeout_s
        self.reconnect_max_s = reconnect_max_s
        self._init_link_events()
        # the port, its reader, the input handed to the tick, the writes
        self.link = SerialLink(url, baud, reconnect_max_s, self.counts, self._report, self._realtime, self._on_line)
        self._lines: queue.Queue = queue.Queue()
        self._state: wire.StateFrame | None = None
        self._state_t = 0.0
        self._prev: tuple[float, np.ndarray, int] | None = None
        self._velocity = np.zeros(profile.dof)
        self._seq = 0
        self._stamp0_ns: int | None = None  # the first setpoint's stamp: sequence = ticks since, mod 256
        self._last_sent_seq: int | None = None
        self._next_sent: dict[int, int] = {}  # sequence -> the one sent after it
        self._unanswered_since: float | None = None
        # setpoints by sequence, with the sequence sent before, to pair with the states answering them
        self._sent: dict[int, tuple[np.ndarray, int | None]] = {}
        self._last_state_seq: int | None = None
        self._command_lock = threading.RLock()  # one command and its reply at a time
        self._late_replies = 0  # prompts still owed by commands that timed out (they may yet come)
        self.line_version = 1  # of the command lines: 2 (numbered, mk2spec.tagged) when the controller has it
        self._line_number = -1  # numbered lines: the last number given (from 0 at every handshake)
        self._streaming = False
        self.end_effector = Mk2Gripper(self)

    def _check_rate(self) -> None:
        self._refuse_rate_over(wire.max_stream_rate_hz(self.baud), wire.STATE_BYTES)

    def _refuse_rate_over(self, limit_hz: float, state_bytes: int) -> None:
        if self.rate_hz > limit_hz:
            raise ValueError(
                f"hal.mk2.rate_hz: {self.rate_hz:g} Hz needs more than {self.baud} baud carries "
                f"({limit_hz:.0f} Hz at most with {state_bytes}-byte state frames at 80% load)"
            )

    def _on_line(self, line: bytes) -> None:
        """A line from the port (the reader's or the tick's), parsed and handled."""
        self._dispatch(self._parse(line))

    @staticmethod
    def _parse(line: bytes):
        """A controller line: a numbered reply (mk2spec.tagged) or anything else (mk2spec.protocol)."""
        return tagged.parse_tagged_reply(line) if line[:1] == b"#" else wire.parse_controller_line(line)

    def _dispatch(self, msg) -> None:
        if isinstance(msg, wire.StateFrame):
            self.counts["states"] += 1
            expected = self._next_sent.get(self._last_state_seq) if self._last_state_seq is not None else None
            if expected is not None and msg.seq != expected:  # a state frame lost on the way
                self.counts["sequence_gaps"] += 1
                self._report("sequence_gaps", expected=expected, got=msg.seq)
            self._last_state_seq = msg.seq
            self._state, self._state_t = msg, time.monotonic()
            self._unanswered_since = None
        elif isinstance(msg, wire.Nak):
            self.counts["naks"] += 1
            self._report("naks", last_good_seq=msg.seq)
        elif isinstance(msg, wire.Garbled):
            if msg.raw + b"\r" == self.link.last_line:
                return  # the echo of the line just sent (NOECHO's own, "NOECHO*hh"): no noise
            key = "bad_checksum" if msg.bad_checksum else "garbled"
            self.counts[key] += 1
            self._report(key, reason=msg.reason)
        elif isinstance(error := msg.msg if isinstance(msg, tagged.Tagged) else msg, wire.ErrorLine):
            self.counts["controller_errors"] += 1
            self._report("controller_errors", text=error.text)
            self._lines.put(msg)
        else:
            self._lines.put(msg)

    def _send(self, data: bytes) -> None:
        self.link.send(data)

    def _send_from_tick(self, data: bytes) -> None:
        self.link.send_from_tick(data)

    def command(self, text: str) -> list[str]:
        """Send one program-mode command; its reply lines up to the prompt (HardwareError on *** or timeout)."""
        with self._command_lock:
            return self._exchange([text])[0]

    def _exchange(
        self,
        commands: list[str],
        window: int = 1,
        timeout_s: float | None = None,
        stop_when=None,
        prompt_times=None,
        answered=None,
    ) -> list[list[str] | None]:
        """Commands with up to `window` in flight (more keeps a slow line busy); each one's reply
        lines up to its prompt. Every line goes out with its checksum. Replies come in the order
        the lines went out, so each pairs with its line: one refused for its checksum was not
        executed and goes out again (CHECKSUM_RETRIES times); any other refusal, or no reply within
        `timeout_s` (default command_timeout_s), is a HardwareError naming the command.
        `stop_when()`, asked before each line: true, no more lines go out; those in flight are
        answered, and the ones never sent have None for their reply. `prompt_times`: a list that
        gets the time each command's answer was complete (the line's measured rate); `answered`:
        command -> callable, called once that command is taken (a MOVES among the points). A refusal
        raises once the lines in flight behind it are answered (their replies would pair with the
        next command's lines), and none goes out after it."""
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        self._before_command()
        while not self._lines.empty():
            self._lines.get_nowait()
        if self.line_version == 2:
            return exchange_tagged(self, commands, window, timeout_s, stop_when, prompt_times, answered)
        return exchange_ordered(self, commands, window, timeout_s, stop_when, prompt_times, answered)

    def _before_command(self) -> None:
        """Hook: program mode waits here for an outstanding poll's answer (replies must pair up)."""

    def line_bytes(self, text: str) -> int:
        """What a command line costs on the wire: its checksum and CR, and its number when numbered."""
        return len(text) + 4 + (tagged.TAG_BYTES - 3 if self.line_version == 2 else 0)

    def next_line_number(self) -> int:
        """Numbered lines: the number of the next line sent (mod 256)."""
        self._line_number = (self._line_number + 1) & 0xFF
        return self._line_number

    def _set_up(self, recovering: bool = False) -> None:
        """The handshake (recovering: the stream left, then RESET and the mode's start), tried again
        whole (each step is harmless to repeat) when noise cost a line of it: a timeout, or a refusal
        (a numbered controller that misread `LINES 1` refuses NOECHO). A recovery's only loop."""
        for attempt in range(1, SETUP_ATTEMPTS + 1):
            try:
                if recovering:
                    self._leave_stream()
                self._handshake()
                if recovering:
                    self.command("RESET")
                    self._start()
                return
            except HardwareError as exc:
                if self.link.port is None or attempt == SETUP_ATTEMPTS:
                    raise
                self.counts["setup_retries"] += 1
                self._report("setup_retried", error=str(exc), attempt=attempt)

    def _handshake(self) -> None:
        self._send(b"\r")  # wake the line; its prompt is drained by the next command
        time.sleep(0.05)
        self.line_version = 1
        try:  # a controller left on numbered lines (the host restarted) takes only this unnumbered
            self.command("LINES 1")
        except ControllerRefused:
            pass  # a controller that has unnumbered lines only
        self.command("NOECHO")
        self.command("CHECKSUM ON")  # from now on the controller refuses any line without a valid *HH
        version = self.command("VER")
        if not version or "MK2" not in version[0]:
            raise HardwareError(f"mk2: {self.url} does not answer as an MK2 controller (VER: {version!r})")
        self.firmware = version[0]
        if tagged.LINES in tagged.line_versions_of(version[0]):
            self.command(f"LINES {tagged.LINES}")
            self.line_version, self._line_number = tagged.LINES, -1
        self._report("link_lines", level="info", version=self.line_version, firmware=self.firmware)
        stat = self.command("STAT")
        bits = int(stat[0].split()[1], 16) if stat and stat[0].startswith("STAT") else 0
        self.command("CON")
        if not bits & wire.ST_HOMED:
            self.command("HOME")

    def _start_stream(self) -> None:
        # Where the arm is, before the first setpoint: the first read reports it.
        reply = self.command("LISTPV POSITION")
        try:
            counts = tuple(int(f.split(":")[1]) for f in reply[0].split())
        except (IndexError, ValueError):
            raise HardwareError(f"mk2: unreadable LISTPV POSITION reply {reply!r}") from None
        if len(counts) != self.profile.dof:
            raise HardwareError(f"mk2: LISTPV POSITION gave {len(counts)} axes, the profile has {self.profile.dof}")
        self.command(self._stream_command())
        self._stream_started()
        self._streaming = True
        self._state = wire.StateFrame(-1, counts, wire.ST_SERVO_ON | wire.ST_HOMED | wire.ST_IN_POSITION, 0)
        self._last_state_seq = None
        self._prev = None
        self._velocity = np.zeros(self.profile.dof)
        self._sent.clear()
        self._next_sent.clear()
        self._stamp0_ns, self._last_sent_seq = None, None
        self._state_t = time.monotonic()
        self._unanswered_since = None
        self.link.hand_input_to_tick()

    def _stream_command(self) -> str:
        """The command that starts the stream (the buffered stream's asks for its buffer)."""
        return f"STREAM {self.rate_hz:g}"

    def _stream_started(self) -> None:
        """The controller streams from a clean start: what the host knew of it is void."""

    # --- lifecycle hooks ------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self.link.open()
        self.link.start_reader()
        self._set_up()

    def _on_activate(self) -> None:
        self._start()

    def _start(self) -> None:
        """After the set-up (activate, recover): begin moving the way this mode does."""
        self._start_stream()

    def _on_deactivate(self) -> None:
        self.link.hand_input_to_reader()
        if self._streaming and not self.link.error:
            try:
                self._send(wire.ExitStream().encode())
            except HardwareError:
                pass
        self._streaming = False

    def _on_write(self, cmd: JointCommand) -> None:
        # five floats: plain Python (round() rounds half to even, as np.rint) beats numpy's per-call
        # cost; the positions as the limit guard just checked them (a list)
        q = self.guard.last_checked_q
        counts = [round(x / r) for x, r in zip(q, self._rpc_list, strict=True)]
        # The sequence number counts the loop's ticks, not the frames: a tick the loop skipped (it
        # overran) shows as a gap, and the controller knows how far apart the samples are.
        if self._stamp0_ns is None:
            self._stamp0_ns = cmd.stamp_ns
        ticks = round((cmd.stamp_ns - self._stamp0_ns) * self.rate_hz * 1e-9)
        seq = ticks & 0xFF
        if seq == self._last_sent_seq:
            seq = (seq + 1) & 0xFF  # two commands in one tick (not the loop's way): keep them apart
        self._send_from_tick(wire.encode_setpoint(seq, counts))
        self._note_sent(seq, cmd.position_rad, self._last_sent_seq)

    def _note_sent(self, seq: int, position_rad: np.ndarray, reference_seq: int | None) -> None:
        """A tick's frame went out: what its state frame will answer (the setpoint of
        `reference_seq` is the reference), the ticks skipped since the last, the reply awaited."""
        self._sent[seq] = (position_rad, reference_seq)
        if self._last_sent_seq is not None:
            if ((seq - self._last_sent_seq) & 0xFF) > 1:
                self.counts["skipped_ticks"] += ((seq - self._last_sent_seq) & 0xFF) - 1
            self._next_sent[self._last_sent_seq] = seq
        self._last_sent_seq = seq
        self.counts["frames_sent"] += 1
        if self._unanswered_since is None:
            self._unanswered_since = time.monotonic()

    def _on_read(self, now_ns: int) -> JointState:
        if self.link.tick_reads.is_set():
            self.link.poll_input()
        if self.link.error:
            raise HardwareError(f"mk2: {self.link.error}")
        st, t = self._state, self._state_t
        # A timeout: the oldest setpoint sent since the newest state frame is too old.
        pending = self._unanswered_since
        if self._streaming and pending is not None and time.monotonic() - pending > self.reply_timeout_s:
            self.counts["timeouts"] += 1
            raise HardwareError(
                f"mk2: no state frame from the controller for {time.monotonic() - pending:.3f} s "
                f"(timeout {self.reply_timeout_s:.3f} s)"
            )
        if st is None:
            raise HardwareError("mk2: no state frame yet")
        counts = np.array(st.counts)
        q = counts * self._rpc
        prev = self._prev
        if prev is not None and t > prev[0]:
            # The controller answers setpoint k when it arrives, one stream period after k-1: the
            # sequence numbers say how far apart two states were taken (the time they were read
            # says only when the tick got to them).
            periods = (st.seq - prev[2]) & 0xFF if st.seq >= 0 and prev[2] >= 0 else 0
            dt = periods / self.rate_hz if periods else t - prev[0]
            self._velocity = (q - prev[1]) / dt
        if prev is None or t > prev[0]:
            self._prev = (t, q, st.seq)
        faults = []
        if st.status & wire.ST_FAULT or st.status & wire.ST_PROTECTIVE_STOP:
            faults.append(st.fault_name or "PROTECTIVE STOP")
        # The controller applies setpoint k-1 when k arrives (its one-period interpolation buffer).
        ref = None
        if st.seq >= 0 and st.seq in self._sent:
            position, before = self._sent[st.seq]
            ref = self._sent[before][0] if before in self._sent else position
        return JointState(
            now_ns,
            t,
            q,
            self._velocity.copy(),
            counts,
            bool(st.status & wire.ST_IN_POSITION),
            bool(st.status & wire.ST_MOVING),
            tuple(faults),
            ref,
        )

    def _gripper_command(self, close: bool) -> None:
        """From the tick: one G frame between two setpoints (6 bytes, never waits for a reply)."""
        self._send_from_tick(wire.GripperFrame(close).encode())
        self.counts["gripper_commands"] += 1

    def _gripper_code(self) -> int:
        st = self._state
        return 0 if st is None else st.gripper

    def _on_error(self, reason: str) -> None:
        # Stop streaming: the controller's own watchdog brings a moving arm to rest.
        self._streaming = False
        self.link.hand_input_to_reader()

    def _on_recover(self) -> bool:
        self.link.hand_input_to_reader()  # the set-up's replies are the reader's to take
        if not self.link.wait_reopened(10.0):
            return False
        self.link.error = None
        try:
            self._set_up(recovering=True)
        except HardwareError as exc:
            self._report("recover_failed", error=str(exc))
            return False  # the link gone again, or SETUP_ATTEMPTS set-ups failed
        return True

    def _leave_stream(self) -> None:  # a recovery's first line, if the controller still streams
        try:
            self._send(wire.ExitStream().encode())
            time.sleep(0.05)
        except HardwareError:
            pass

    def _on_shutdown(self) -> None:
        self.link.stop()

    def stats(self) -> dict[str, int]:
        return {**self.counts, "line_version": self.line_version}
