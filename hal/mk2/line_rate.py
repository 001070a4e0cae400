"""What the serial line really carries against what its baud rate says (program mode): a
streamed start (`MOVES ... STREAM`) plans its points' deadlines with it (hal/mk2/uploader.py).

Measured from the spacing of the replies to lines sent back to back, all of them answered and
none stopped for: the replies waited for, the controller's reports on the downlink and the host's
own scheduling all show in it."""

from __future__ import annotations

from collections import deque

# Uploads of this many lines at least are measured; before any, points are taken to go up this
# much slower than the baud rate says (at 9600 baud, against firmware_sim on a pty, 1.05-1.3 was
# measured).
SAMPLE_LINES = 8
UNMEASURED_FACTOR = 1.3
KEPT = 5  # the last uploads measured


class LineRate:
    def __init__(self, baud: int):
        self.baud = baud
        self._factors: deque[float] = deque(maxlen=KEPT)  # the last uploads' time / nominal time

    @property
    def measured(self) -> bool:
        return bool(self._factors)

    def note(self, line_bytes: list[int], prompt_times_s: list[float]) -> None:
        """An upload of lines of `line_bytes` bytes each, sent back to back, and the times their
        replies came; measured only when every line was answered and there were enough."""
        if len(prompt_times_s) == len(line_bytes) >= SAMPLE_LINES:
            nominal_s = 10.0 * sum(line_bytes[1:]) / self.baud  # 10 bits a byte on the wire
            self._factors.append((prompt_times_s[-1] - prompt_times_s[0]) / nominal_s)

    @property
    def factor(self) -> float:
        """How much longer lines take than the baud rate says: the worst of the last uploads,
        UNMEASURED_FACTOR before any. Never below 1: no line carries more than its baud rate
        (replies read in one chunk can space closer than their lines did: firmware_sim takes what
        the pty hands it at once)."""
        return max(1.0, max(self._factors, default=UNMEASURED_FACTOR))
