"""The real-time loop: one thread, a fixed rate, absolute deadlines on the one monotonic clock.

Deadline k is t0 + k * period, whatever the previous tick took, so lateness does not accumulate.
The tick is handed its deadline, not the time it woke up: every sample of the trajectory lies on
the regular grid, whatever the wake-up jitter. That matters wherever the setpoints travel without
a time stamp (the MK2 stream: the controller applies them one period apart and differentiates
them for its feed-forward, so 0.25 ms of jitter at 80 deg/s would read as ~30 rad/s^2).
A tick that ends after the next deadline is an overrun; the deadlines it covered are skipped
(counted as missed) rather than run late in a burst. A late tick is not a danger by itself (the
stream's controller interpolates across a skipped tick; a program-mode controller runs the motion
on its own): `max_consecutive_overruns` in a row call `on_overrun_limit`, which pickd logs as a
warning. The loop does no planning and no I/O but the HAL's. `after_tick(deadline, wake, end)`
sees every tick's timing (the real-time process sends it with the tick's sample).
"""

from __future__ import annotations

import os
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def take_realtime(priority: int) -> str:
    """SCHED_FIFO `priority` for the calling thread (and the threads it starts after) when asked
    (> 0) and permitted (root, CAP_SYS_NICE, RLIMIT_RTPRIO as systemd's LimitRTPRIO sets it); what
    it got, as "SCHED_FIFO n" or "normal (reason)"."""
    if priority <= 0:
        return "normal (realtime_priority = 0)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (PermissionError, OSError) as exc:
        return f"normal ({exc.strerror or exc})"


@dataclass(frozen=True)
class LoopStats:
    ticks: int
    overruns: int
    missed_deadlines: int
    consecutive_overruns: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float


class RealTimeLoop:
    def __init__(
        self,
        tick: Callable[[int], None],
        rate_hz: float,
        clock,
        max_consecutive_overruns: int = 5,
        on_overrun_limit: Callable[[int], None] | None = None,
        history: int = 60_000,
        realtime_priority: int = 0,
        heartbeat: Callable[[int], None] | None = None,
        after_tick: Callable[[int, int, int], None] | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError(f"loop.rate_hz: expected > 0 Hz, got {rate_hz}")
        self.tick = tick
        self.period_ns = int(round(1e9 / rate_hz))
        self.clock = clock
        self.max_consecutive_overruns = max_consecutive_overruns
        self.on_overrun_limit = on_overrun_limit
        self.ticks = 0
        self.overruns = 0
        self.missed = 0
        self.consecutive = 0
        self.lateness_ns: deque[int] = deque(maxlen=history)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_tick_ns = 0  # for watchdogs that watch the loop's own progress
        self.realtime_priority = realtime_priority
        self.heartbeat = heartbeat  # called after every tick (systemd's watchdog rides on it)
        self.after_tick = after_tick
        self.scheduling = "normal"  # what the loop thread got: "SCHED_FIFO n" or "normal (reason)"

    def _raise_priority(self) -> None:
        """SCHED_FIFO for this thread when configured and permitted (root, CAP_SYS_NICE, or
        systemd's CPUSchedulingPolicy); otherwise the loop runs at normal priority and says so."""
        if self.realtime_priority > 0:
            self.scheduling = take_realtime(self.realtime_priority)

    def run(self, max_ticks: int | None = None) -> None:
        """Run in the calling thread until stop() (or max_ticks)."""
        self._raise_priority()
        clock, period = self.clock, self.period_ns
        deadline = clock.now_ns() + period
        while not self._stop.is_set():
            clock.sleep_until(deadline)
            start = clock.now_ns()
            self.lateness_ns.append(start - deadline)
            self.tick(deadline)
            end = clock.now_ns()
            self.ticks += 1
            self.last_tick_ns = start
            this_deadline = deadline
            deadline += period
            if end > deadline:
                skipped = (end - deadline) // period + 1
                self.overruns += 1
                self.missed += int(skipped)
                self.consecutive += 1
                deadline += skipped * period
                if self.consecutive == self.max_consecutive_overruns and self.on_overrun_limit is not None:
                    self.on_overrun_limit(self.consecutive)
            else:
                self.consecutive = 0
            if self.after_tick is not None:
                self.after_tick(this_deadline, start, end)
            if self.heartbeat is not None:
                self.heartbeat(start)
            if max_ticks is not None and self.ticks >= max_ticks:
                break

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="rt-loop", daemon=True)
        self._thread.start()

    def stop(self, join: bool = True) -> None:
        self._stop.set()
        if join and self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> LoopStats:
        late = np.array(self.lateness_ns, dtype=float) / 1000.0 if self.lateness_ns else np.zeros(1)
        return LoopStats(
            self.ticks,
            self.overruns,
            self.missed,
            self.consecutive,
            float(np.percentile(late, 50)),
            float(np.percentile(late, 99)),
            float(late.max()),
        )
