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


class Mk2BufferedStream(Mk2SerialHardware):
    def __init__(self, profile, record_ticks: int = 4, buffer: bool = True, **settings):
        if not buffer:
            raise ValueError("hal.mk2.buffer: the buffered stream is this class (open_mk2 picks the plain one)")
        if not 1 <= record_ticks <= 16 or bs.TICK_MODULUS % record_ticks:
            raise ValueError(f"hal.mk2.record_ticks: expected 1..16 dividing 256, got {record_ticks}")
        self.record_ticks = record_ticks
        super().__init__(profile, **settings)
        span_s = (bs.TICK_MODULUS - bs.RECORD_BEHIND_TICKS - 3 * record_ticks) / self.rate_hz
        self._records_per_tick = bs.records_per_tick(self.baud, self.rate_hz)
        self.setpoint_sink = SetpointSink(span_s=span_s, rows_per_tick=self._records_per_tick * record_ticks)
        self._feed_rows = RowFeed()
        self._records = RecordQueue(record_ticks, int(round(1e9 / self.rate_hz)), profile.dof)
        self._fill_records = 0
        self._tick_stamps: dict[int, int] = {}  # a tick's number mod 256 -> its stamp (ns)

    def _check_rate(self) -> None:
        self._refuse_rate_over(bs.max_buffered_rate_hz(self.baud), bs.BUFFERED_STATE_BYTES)

    def _stream_command(self) -> str:
        return f"STREAM {self.rate_hz:g} BUFFER {self.record_ticks}"

    def _stream_started(self) -> None:
        self._feed_rows.forget()  # the controller's ring starts empty
        self._records.clear()

    def _on_line(self, line: bytes) -> None:
        state = bs.parse_buffered_state(line) if self._streaming else None
        if isinstance(state, bs.BufferedState):
            self._fill_records = state.fill_records
            state = wire.StateFrame(state.tick, state.counts, state.status, state.fault, state.gripper)
        self._dispatch(state if state is not None else self._parse(line))

    def _dispatch(self, msg) -> None:
        if isinstance(msg, wire.Nak) and self._streaming:
            # The refused line may have been a record: whatever the controller holds, send it again.
            self._feed_rows.forget()
            self._records.clear()
        super()._dispatch(msg)
        if isinstance(msg, wire.StateFrame) and (stamp := self._tick_stamps.get(msg.seq)) is not None:
            self._state_t = stamp * 1e-9  # sampled at its tick (the controller's clock is locked to them)

    def _on_write(self, cmd: JointCommand) -> None:
        if self._stamp0_ns is None:
            self._stamp0_ns = cmd.stamp_ns
        tick = round((cmd.stamp_ns - self._stamp0_ns) * self.rate_hz * 1e-9)
        update = self._feed_rows.update(cmd)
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

    def stats(self) -> dict[str, int | float]:
        return {**super().stats(), "buffer_fill_s": round(self._fill_records * self.record_ticks / self.rate_hz, 3)}
