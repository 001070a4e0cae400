"""This process standing still (SIGSTOP, a hypervisor's steal, a long collection), as the HAL's
read sees it: a gap between the tick's reads longer than `gap_s`. Its link threads stood still
with it, so what the hardware sent meanwhile is still to be read: a link's silence counts from
`since`, the end of the last stall, never across it (the CAN master's liveness, program mode's
polls)."""

from __future__ import annotations


class ProcessStalls:
    def __init__(self, gap_s: float) -> None:
        self.gap_s = gap_s
        self.since = 0.0  # the end of the last stall (time.monotonic() s)
        self._last_read_s: float | None = None

    def read(self, now_s: float) -> bool:
        """A read at `now_s`: True when it ends a stall."""
        stalled = self._last_read_s is not None and now_s - self._last_read_s > self.gap_s
        if stalled:
            self.since = now_s
        self._last_read_s = now_s
        return stalled
