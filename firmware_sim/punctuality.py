"""The simulated hardware says when it was not punctual itself: a real controller has a CPU of its
own, this one shares the host's, and a HIL run that fails on a late drive should name the rig, not
pickd. A watch notes the gaps between a loop's beats; one longer than its limit is counted and
told on stderr (one line, `firmware_sim: ...`, at most a few a second)."""

from __future__ import annotations

import sys
import time

TELL_EVERY_S = 0.25


class StallWatch:
    def __init__(self, what: str, limit_s: float, clock=time.monotonic, out=sys.stderr):
        self.what, self.limit_s, self.clock, self.out = what, limit_s, clock, out
        self.stalls = 0
        self.longest_s = 0.0
        self._last: float | None = None
        self._told = -1e9

    def beat(self) -> None:
        now = self.clock()
        if self._last is not None:
            gap = now - self._last
            if gap > self.limit_s:
                self.stalls += 1
                self.longest_s = max(self.longest_s, gap)
                if now - self._told >= TELL_EVERY_S:
                    self._told = now
                    print(
                        f"firmware_sim: {self.what}: {gap:.3f} s between beats (limit {self.limit_s:g} s; "
                        f"{self.stalls} so far)",
                        file=self.out,
                        flush=True,
                    )
        self._last = now
