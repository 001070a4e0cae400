"""How much slower a noisy line carries a streamed start's points than its rate says.

On numbered lines every falter costs line time the rate measured on a clean line does not show:
a line sent again (its answer lost or garbled, a later line answered first) or refused for its
checksum goes up once more, and a lost answer that no later one reveals waits out the reply time
first (a timeout). A streamed start plans its points against the line's rate
(mk2spec.spline.stream_prefix); on a line that faltered lately the points behind its `MOVES`
then came late and the controller stopped on the path, `LATE POINT` (the flowing cycle's long
ways out through bench.noisy_cycles' 5% garbled and 2% lost frames: 1 cycle in 57,
docs/reliability.md). The factor here stretches the line's time per byte by what the falters of
the last `memory_s` cost per line sent, so the prefix grows with the noise and a clean line pays
nothing.

    factor = 1 + (resends + checksum refusals) / lines + timeouts * reply_timeout_s / (lines * line_s)

where line_s is a point's line at the measured rate. Counted from the driver's own counters.
"""

from __future__ import annotations

from collections import deque

MIN_LINES = 20  # fewer lines sent in the memory than this: too few to tell a rate, the factor is 1


class LineNoise:
    def __init__(self, memory_s: float):
        self.memory_s = memory_s
        self._samples: deque[tuple[float, int, int, int]] = deque()  # (t, lines, again, timeouts)

    def note(self, now_s: float, lines: int, again: int, timeouts: int) -> None:
        """The driver's counters now: lines sent, lines sent again or refused for their checksum,
        waits that timed out."""
        self._samples.append((now_s, lines, again, timeouts))
        while len(self._samples) > 1 and now_s - self._samples[1][0] >= self.memory_s:
            self._samples.popleft()

    def factor(self, line_s: float, reply_timeout_s: float) -> float:
        """How much longer a line takes than its rate says, over the memory (1 on a clean line)."""
        if len(self._samples) < 2:
            return 1.0
        _, l0, a0, w0 = self._samples[0]
        _, l1, a1, w1 = self._samples[-1]
        lines = l1 - l0
        if lines < MIN_LINES or line_s <= 0:
            return 1.0
        return 1.0 + (a1 - a0) / lines + (w1 - w0) * reply_timeout_s / (lines * line_s)
