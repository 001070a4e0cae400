"""The one clock: time.monotonic_ns() in the loop and in the records; a simulated twin for tests."""

from __future__ import annotations

import threading
import time


class MonotonicClock:
    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        delay = (deadline_ns - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)


class SimulatedClock:
    """Time that jumps to each deadline: the loop runs as fast as the machine allows."""

    def __init__(self, start_ns: int = 1_000_000_000, speedup: float | None = None):
        """speedup None: as fast as possible; else at most that many times real time."""
        self._now = start_ns
        self._lock = threading.Lock()
        self.speedup = speedup

    def now_ns(self) -> int:
        with self._lock:
            return self._now

    def sleep_until(self, deadline_ns: int) -> None:
        if self.speedup:
            ahead = (deadline_ns - self.now_ns()) * 1e-9
            if ahead > 0:
                time.sleep(ahead / self.speedup)
        with self._lock:
            self._now = max(self._now, deadline_ns)

    def advance(self, dt_ns: int) -> None:
        with self._lock:
            self._now += dt_ns
