"""The cyclic exchange kept going from a thread of its own while the loop does not tick it: during
set-up (canopen's 402 state machine needs the RPDOs and SYNC, and the drives' SYNC watchdog counts)
and after a fault (the quick-stop controlword goes out with every SYNC, so the positions keep
coming while the arm stops). The loop's first write stops it."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can


class CycleKeeper:
    def __init__(self, rate_hz: float, cycle: Callable[[threading.Event], None]) -> None:
        # cycle(stopped): one cycle, sent under the master's send lock unless `stopped` is set by then
        self._period_s = 1.0 / rate_hz
        self._cycle = cycle
        self._stopped: threading.Event | None = None

    @property
    def running(self) -> bool:
        return self._stopped is not None

    def start(self) -> None:
        self.stop()
        stopped = threading.Event()  # each keeper its own: one stopped never runs again
        self._stopped = stopped
        threading.Thread(target=self._keep, args=(stopped,), name="canopen-keeper", daemon=True).start()

    def stop(self) -> None:
        """Non-blocking: the keeper checks its flag under the send lock before each cycle."""
        stopped, self._stopped = self._stopped, None
        if stopped is not None:
            stopped.set()

    def _keep(self, stopped: threading.Event) -> None:
        next_t = time.monotonic()
        while not stopped.is_set():
            try:
                self._cycle(stopped)
            except (can.CanError, OSError, RuntimeError, AttributeError):
                pass  # the receive thread reports a lost link
            next_t += self._period_s
            stopped.wait(max(0.0, next_t - time.monotonic()))
