"""Program mode's windowed lines: commands and points with several in flight at once, the stamps
asked for (MSTAT) going along with them, and the line's measured rate.

Lockstep would idle the 9600-baud line for every reply; UPLOAD_WINDOW lines in flight keep it
busy. No poll goes out meanwhile (its answer would not pair up): the replies themselves show the
link lives. A run or a stop asked for while points go up goes between two lines (the worker's
urgent items, hal/mk2/worker.py)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from hal.base import HardwareError
from hal.mk2.line_rate import LineRate
from hal.mk2.upload import line as _line
from hal.mk2.uploader import UPLOAD_WINDOW
from mk2spec import protocol as wire

if TYPE_CHECKING:
    from hal.mk2.program import Mk2ProgramHardware


class WindowedLines:
    def __init__(self, hw: Mk2ProgramHardware, baud: int) -> None:
        self._hw = hw
        self.rate = LineRate(baud)

    def batch(self, lines: list[str], window: int = UPLOAD_WINDOW, timeout_s: float | None = None) -> None:
        """Commands that each answer Done., `window` in flight."""
        hw = self._hw
        with hw._command_lock:
            hw._exchange(lines, window, timeout_s)

    def upload(
        self,
        lines: list[str],
        timeout_s: float | None,
        answered: dict[str, Callable[[], None]] | None = None,
        dropped: Callable[[], bool] | None = None,
    ) -> None:
        """SETPV lines with the window kept full (the controller reports on its own: no poll goes
        between them). A run or a stop asked for meanwhile (urgent) goes between two lines; the
        stamps asked for (MSTAT: read only, so it may share the window) go along with the points.
        `answered`: as for the exchange (a streamed MOVES among the points); `dropped()`: true once
        a stop went out between two lines, the rest does not (a MOVES among them must not run)."""
        hw = self._hw
        mirror, worker = hw._mirror, hw.worker
        rest, prompts, first = list(lines), [], True
        while rest:
            worker.run_urgent()
            if worker.recovering or (dropped is not None and dropped()):
                return
            asks = list(mirror.asks)
            mirror.asks.clear()
            batch = [_line(wire.mstat(k)) for k in asks] + rest
            try:
                with hw._command_lock:
                    replies = hw._exchange(
                        batch,
                        UPLOAD_WINDOW,
                        timeout_s,
                        stop_when=lambda: bool(worker.urgent) or bool(mirror.asks) or worker.recovering,
                        prompt_times=prompts if first and not asks else None,
                        answered=answered,
                    )
            except HardwareError:
                mirror.unasked(asks)
                raise
            first = False
            for k, reply in zip(asks, replies[: len(asks)], strict=True):
                if reply is None:
                    mirror.asks.append(k)  # not sent: next time
                else:
                    mirror.note_stamps(k, reply)
            rest = [line for line, reply in zip(rest, replies[len(asks) :], strict=True) if reply is None]
        self.note_rate(lines, prompts)

    def run_asks(self) -> None:
        """The stamps asked for, when nothing is uploading; a failure is the next read's error."""
        hw = self._hw
        mirror = hw._mirror
        if not mirror.asks:
            return
        asks = list(mirror.asks)
        mirror.asks.clear()
        try:
            with hw._command_lock:
                replies = hw._exchange([_line(wire.mstat(k)) for k in asks], UPLOAD_WINDOW)
        except HardwareError as exc:
            mirror.unasked(asks)
            hw._job_error = str(exc)
            return
        for k, reply in zip(asks, replies, strict=True):
            mirror.note_stamps(k, reply)

    def note_rate(self, lines: list[str], prompts: list[float]) -> None:
        """The lines' replies' times measure how fast points really go up (hal/mk2/line_rate.py)."""
        self.rate.note([self._hw.line_bytes(line) for line in lines], prompts)
