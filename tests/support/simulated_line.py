"""The host's side of a numbered line (mk2spec.tagged) to a real simulated controller, in-process on
a simulated clock, for the exchanges (hal.mk2.tagged_exchange; unnumbered, hal.mk2.ordered_exchange)
and the queue's ids."""

from __future__ import annotations

import math
import queue
from collections import Counter

import numpy as np

from firmware_sim.controller import Mk2Controller
from hal.mk2.tagged_exchange import exchange_tagged
from mk2spec import protocol as wire
from mk2spec import tagged
from mk2spec.robot import default_profile

STEP_S = 0.001


def text_of(command: wire.Command) -> str:
    """A command as the driver hands it to the exchange (which numbers and checksums it)."""
    return " ".join((command.verb, *command.args))


class SimulatedLine:
    """The host's side of a line to a real Mk2Controller on a simulated clock: what the exchange
    needs of a driver (`_send`, `_lines`, `counts`, `_report`, `next_line_number`). `downlink(line)`
    decides each reply line's fate: a list of (delay_s, bytes) to deliver (empty: lost)."""

    def __init__(self, downlink=None, uplink=None, numbered: bool = True):
        self.ctl = Mk2Controller(default_profile())
        self.t = 0.0
        self.counts: Counter = Counter()
        self.reports: list[tuple[str, dict]] = []
        self.sent: list[bytes] = []
        self._downlink = downlink or (lambda line: [(0.0, line)])
        self._uplink = uplink or (lambda data: data)  # what a host line becomes on the way up
        self._splitter = wire.LineSplitter()
        self._due: list[tuple[float, bytes]] = []
        self._number = -1
        self._lines = self  # the exchange reads `hw._lines.get(timeout=...)`
        for text in ("NOECHO", "HOME", *(["LINES 2"] if numbered else [])):
            self.ctl.receive(text.encode() + b"\r", self.t)
        self.ctl.take_output(self.t)
        assert self.ctl.line_version == (2 if numbered else 1)

    def monotonic(self) -> float:
        """The exchange's clock: the simulated one."""
        return self.t

    def next_line_number(self) -> int:
        self._number = (self._number + 1) & 0xFF
        return self._number

    def _send(self, data: bytes) -> None:
        self.sent.append(data)
        self.ctl.receive(self._uplink(data), self.t)

    def _report(self, event: str, **fields) -> None:
        self.reports.append((event, fields))

    def get(self, timeout: float):
        """The next reply line due, advancing the clock; queue.Empty after `timeout` of silence."""
        until = self.t + timeout
        while True:
            self.ctl.tick(self.t)
            for line in self._splitter.feed(self.ctl.take_output(self.t)):
                self._due.extend((self.t + d, b) for d, b in self._downlink(line))
            self._due.sort(key=lambda x: x[0])
            if self._due and self._due[0][0] <= self.t:
                _, line = self._due.pop(0)
                return tagged.parse_tagged_reply(line) if line[:1] == b"#" else wire.parse_controller_line(line)
            if self.t >= until:
                raise queue.Empty
            self.t += STEP_S

    def exchange(self, commands, window=4, timeout_s=0.1):
        return exchange_tagged(self, commands, window, timeout_s)

    def run(self, seconds: float, poll_every_s: float = 0.1) -> None:
        """The controller's own time goes on, the host polling it (its host watchdog)."""
        end, last = self.t + seconds, self.t
        while self.t < end:
            self.t += STEP_S
            self.ctl.tick(self.t)
            if self.t - last >= poll_every_s:
                self.poll()
                last = self.t

    def poll(self) -> wire.ProgramState:
        """A poll `Q` and its answer (the controller's P frame); what else was due is dropped."""
        self.ctl.receive(b"Q\r", self.t)
        lines = self._splitter.feed(self.ctl.take_output(self.t))
        frames = [m for m in map(wire.parse_controller_line, lines) if isinstance(m, wire.ProgramState)]
        return frames[-1]

    def upload(self, name: str, seg, n: int) -> int:
        """A segment's n points, equally spaced in time, into vector `name`: its MOVES' duration in ms."""
        rpc = self.ctl.profile.rad_per_count
        t = np.linspace(0.0, seg.duration_s, n)
        s, _, _ = seg.sample_s(t)
        at = seg.start_rad + s[:, None] * seg.delta_rad
        points = [text_of(wire.setpv(name, i + 1, np.rint(q / rpc))) for i, q in enumerate(at)]
        assert self.exchange([text_of(wire.dimp(name, n))], window=1) == [["Done."]]
        assert all(r == ["Done."] for r in self.exchange(points))
        return math.ceil(seg.duration_s * 1000)
