"""This process standing still (SIGSTOP, a hypervisor's steal, a long collection), as the HAL's
read sees it: a gap between the tick's reads longer than `gap_s`. Its link threads stood still
with it, so what the hardware sent meanwhile is still to be read: a link's silence counts from
`since`, the end of the last stall, never across it (the CAN master's liveness, program mode's
polls)."""

from __future__ import annotations

import queue
import time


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


# A gap this long (between the tick's reads, or a wait's wake-up past its timeout): this process
# stood still, not the line (a thread's wake-up on a busy 2-core VM is late by a few ms, p99 ~3 ms).
STOOD_STILL_S = 0.05


def get_across_stalls(lines: queue.Queue, timeout_s: float, gap_s: float = STOOD_STILL_S):
    """`lines.get(timeout=timeout_s)`, but a wait this process overslept by more than `gap_s`
    (it stood still, and its reader thread with it) waits once more: what the other end sent
    meanwhile is still in the OS's buffer, to be read, and no timeout is counted that the line
    never had (docs/reliability.md). Raises queue.Empty as `get` does."""
    start_s = time.monotonic()
    try:
        return lines.get(timeout=timeout_s)
    except queue.Empty:
        if time.monotonic() - start_s - timeout_s <= gap_s:
            raise
    return lines.get(timeout=timeout_s)
