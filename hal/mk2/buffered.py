"""The MK2 stream, buffered (docs/mk2-protocol.md, "Buffered stream"; the frames are
mk2spec.buffered_stream): the controller holds the future the host sent and runs it on its own
clock, locked to the host's tick frames, so a stall of pickd within the span never reaches the arm.

The link is the plain stream's (hal.mk2.driver: the port, the reader that parks while the tick
reads, the non-blocking writes). Every tick `write` sends the window's new rows on the record grid
as B frames (hal.record_queue: every `record_ticks`-th tick, the nearest first, as many as the
uplink carries beside the tick frame), then the T frame of its tick; `read` returns the newest W
frame: the state the controller sampled at that tick, against that tick's row (the controller
followed it there: no period of latency), and the records it holds (`buffer_fill_s` in status).
A line the controller refused for its checksum (N) may have been a record: the host then forgets
what the controller holds and sends its window again, from its head. Running dry while moving is
the controller's UNDERRUN: a stop along the rows' path, reported in the state frames.

A stop (`JointCommand.halt`, the executor's stop) is the controller's: the H frame of the stop's
first tick asks it to brake along the rows it holds from that tick's row on (mk2spec.row_buffer's
halt: at the bound, on the path, no fault). Until a state frame at or after that tick shows the
controller at rest again (no ST_HALT), and after that while the host holds (the run's end, at
rest, holds the arm where it is measured), each tick sends its tick frame alone (records would be
dropped; the controller holds the one row where it stopped), and the tick's setpoint (the host's
own stop, then its hold) is the reference the state is read against. The host's stop is the same
brake at most a few tenths of a degree apart (its law is the plan's, 97% of the bound on a curve),
so a hold sent at the host's stop point could be a step of that much: the controller's own rest is
kept instead. The next motion (planned from the arm as measured) goes out whole from there. An H
frame that did not arrive (refused for its checksum, or a state after it moving without ST_HALT)
is sent again.

The start's gate (`start_span_s`, loop.span_s's 0.2 s; sent as `STREAM ... START ticks`): a motion
from rest leaves its last row at rest only once a stall that long from there would still end with
the arm stopped on the rows the controller holds, so a stall of pickd within the start's lead
delays the start instead of running the arm dry at low speed. The controller's
rows then run behind the host's ticks by the D frames' slip; a state's reference is the row sent
that many ticks before its own tick (it follows that row), and the slip is taken back at rest.
"""

from __future__ import annotations

import numpy as np

from hal.base import JointCommand
from hal.mk2.driver import Mk2SerialHardware
from hal.parts import SetpointSink
from hal.record_queue import RecordQueue
from hal.row_feed import RowFeed
from mk2spec import buffered_stream as bs
from mk2spec import protocol as wire

PLANNED_LOOKBACK_TICKS = 16  # a hold's ticks skipped in a row that still name its row (80 ms)


class Mk2BufferedStream(Mk2SerialHardware):
    def __init__(self, profile, record_ticks: int = 4, buffer: bool = True, start_span_s: float = 0.2, **settings):
        if not buffer:
            raise ValueError("hal.mk2.buffer: the buffered stream is this class (open_mk2 picks the plain one)")
        if not 1 <= record_ticks <= 16 or bs.TICK_MODULUS % record_ticks:
            raise ValueError(f"hal.mk2.record_ticks: expected 1..16 dividing 256, got {record_ticks}")
        if not 0.0 <= start_span_s <= 0.5:
            raise ValueError(f"hal.mk2.start_span_s: expected 0 to 0.5 s, got {start_span_s}")
        self.record_ticks, self.start_span_s = record_ticks, start_span_s
        super().__init__(profile, **settings)
        span_s = (bs.TICK_MODULUS - bs.RECORD_BEHIND_TICKS - 3 * record_ticks) / self.rate_hz
        self._records_per_tick = bs.records_per_tick(self.baud, self.rate_hz)
        # the controller's rows end a record before its last record (the interpolation's next point),
        # a burst takes effect at the next tick frame, and one record more so that a start without a
        # stall always finds the gate open (with two, 3 of 8 were held a tick)
        lag = 3 * record_ticks if start_span_s else 0
        self.setpoint_sink = SetpointSink(span_s, self._records_per_tick * record_ticks, lag)
        self._feed_rows = RowFeed()
        self._records = RecordQueue(record_ticks, int(round(1e9 / self.rate_hz)), profile.dof)
        self._fill_records = 0
        self._tick_stamps: dict[int, int] = {}  # a tick's number mod 256 -> its stamp (ns)
        self._slip_ticks = 0  # the start's gate: the controller's rows this many ticks behind ours
        # a tick mod 256 -> (the tick, the position its row holds): a skipped tick of a hold leaves
        # the entry of 256 ticks before, which is no row of now (a 16.8 deg reference once)
        self._planned: dict[int, tuple[int, np.ndarray]] = {}
        self._halt_tick: int | None = None  # the tick the halt's H frame was sent at, until it is over
        self._halt_seen = False  # a state frame showed the controller braking on it
        self._halt_resend = False  # the H frame did not arrive: sent again with the next tick
        self._halt_over = False  # a state frame at or after its tick showed it at rest again

    def _check_rate(self) -> None:
        self._refuse_rate_over(bs.max_buffered_rate_hz(self.baud), bs.BUFFERED_STATE_BYTES)

    def _stream_command(self) -> str:
        gate = "" if not self.start_span_s else f" START {round(self.start_span_s * self.rate_hz)}"
        return f"STREAM {self.rate_hz:g} BUFFER {self.record_ticks}{gate}"

    def _stream_started(self) -> None:
        self._feed_rows.forget()  # the controller's ring starts empty
        self._records.clear()
        self._slip_ticks = 0
        self._halt_tick, self._halt_seen, self._halt_over, self._halt_resend = None, False, False, False

    def _on_line(self, line: bytes) -> None:
        state = bs.parse_buffered_state(line) if self._streaming else None
        if isinstance(state, bs.SlipFrame):
            if state.slip_ticks and not self._slip_ticks:
                self.counts["start_holds"] += 1
                self._report("start_holds", level="info", tick=state.tick)
            self._slip_ticks = state.slip_ticks
            return
        if isinstance(state, bs.BufferedState):
            self._fill_records = state.fill_records
            if self._halt_tick is not None and (state.tick - self._halt_tick) & 0xFF < 0x80:
                # At or after the halt's tick (its H frame went before that tick's T frame).
                halting, moving = bool(state.status & wire.ST_HALT), bool(state.status & wire.ST_MOVING)
                self._halt_seen |= halting
                if not halting and (self._halt_seen or not moving):
                    self._halt_over = True  # at rest on the path (or there was nothing to brake)
                elif not halting:
                    self._halt_resend = True  # moving, and the H frame never arrived
            state = wire.StateFrame(state.tick, state.counts, state.status, state.fault, state.gripper)
        self._dispatch(state if state is not None else self._parse(line))

    def _dispatch(self, msg) -> None:
        if isinstance(msg, wire.StateFrame) and self._slip_ticks and msg.seq in self._sent:
            # Behind by the slip, the arm follows the row of an earlier tick (perhaps one the host
            # stalled through: the window before the stall planned it): that row is the reference.
            ran = self._planned_row(msg.seq)
            if ran is not None:
                self._sent[msg.seq] = (ran, msg.seq)
        if isinstance(msg, wire.Nak) and self._streaming:
            # The refused line may have been a record: whatever the controller holds, send it again.
            self._feed_rows.forget()
            self._records.clear()
            if self._halt_tick is not None and not self._halt_seen:
                self._halt_resend = True  # or the halt
        super()._dispatch(msg)
        if isinstance(msg, wire.StateFrame) and (stamp := self._tick_stamps.get(msg.seq)) is not None:
            self._state_t = stamp * 1e-9  # sampled at its tick (the controller's clock is locked to them)

    def _planned_row(self, seq: int) -> np.ndarray | None:
        """The row the arm ran at the state of tick `seq`, `_slip_ticks` behind it: the one planned
        for that tick, or for the last tick before it that planned one (a tick the host skipped
        planned none: a motion's windows planned it ahead, a hold's did not and holds the same)."""
        stamp = self._tick_stamps.get(seq)
        if stamp is None:
            return None
        target = self._tick_of(stamp) - self._slip_ticks
        for tick in range(target, target - PLANNED_LOOKBACK_TICKS, -1):
            entry = self._planned.get(tick & 0xFF)
            if entry is not None and entry[0] == tick:
                return entry[1]
        return None

    def _tick_of(self, stamp_ns: int) -> int:
        """The host's tick a stamp falls on, counted from the stream's first setpoint."""
        return round((stamp_ns - self._stamp0_ns) * self.rate_hz * 1e-9)

    def _on_write(self, cmd: JointCommand) -> None:
        if self._stamp0_ns is None:
            self._stamp0_ns = cmd.stamp_ns
        tick = self._tick_of(cmd.stamp_ns)
        if self._halt_tick is not None and self._halt_over and not cmd.halt and not cmd.is_hold:
            # The controller at rest where it stopped, holding that one row, and a motion to come
            # (planned from the arm as it stands): its window goes whole.
            self._halt_tick, self._halt_seen, self._halt_over, self._halt_resend = None, False, False, False
            self._feed_rows.forget()
            self._records.clear()
        if cmd.halt or self._halt_tick is not None:
            self._write_halting(cmd, tick)
            return
        update = self._feed_rows.update(cmd)
        first = self._tick_of(update.first_stamp_ns)
        for i, row in enumerate(update.rows):  # one tick apart (the loop's windows)
            self._planned[(first + i) & 0xFF] = (first + i, row[: self.profile.dof])
        self._records.put(update, self._stamp0_ns, whole=update.first_stamp_ns == cmd.stamp_ns)
        rpc = self._rpc
        frames = [
            bs.RecordFrame(k, tuple(np.rint(q / rpc).astype(np.int64).tolist())).encode()
            for k, q in self._records.take(self._records_per_tick)
        ]
        seq = tick & 0xFF
        self._send_from_tick(b"".join(frames) + bs.TickFrame(tick).encode())
        self.counts["records"] += len(frames)
        # The W frame of this tick answers it with the state at this tick: its reference is this
        # tick's own row (no period of latency, as the plain stream has).
        self._note_sent(seq, cmd.position_rad, seq)
        self._tick_stamps[seq] = cmd.stamp_ns

    def _write_halting(self, cmd: JointCommand, tick: int) -> None:
        """A tick of the controller's stop: its H frame first (once), then the tick frame alone."""
        seq = tick & 0xFF
        halt = b""
        if self._halt_tick is None or self._halt_resend:
            self._halt_tick, self._halt_resend = tick, False
            halt = bs.HaltFrame(tick).encode()
            self.counts["halts"] += 1
            self._report("halt", level="info", tick=tick)
        self._planned[seq] = (tick, cmd.position_rad)
        self._send_from_tick(halt + bs.TickFrame(tick).encode())
        self._note_sent(seq, cmd.position_rad, seq)
        self._tick_stamps[seq] = cmd.stamp_ns

    def stats(self) -> dict[str, int | float]:
        fill_s = round(self._fill_records * self.record_ticks / self.rate_hz, 3)
        return {**super().stats(), "buffer_fill_s": fill_s, "slip_s": round(self._slip_ticks / self.rate_hz, 3)}
