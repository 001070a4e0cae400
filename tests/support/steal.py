"""The hypervisor's steal time, sampled, so a late real-time tick can be weighed against it.

On a virtual machine the host may run other guests on this guest's CPUs: the kernel counts that
time as steal (/proc/stat, the eighth value of a `cpu` line, in clock ticks). No scheduling policy
inside the guest gets it back, so a SCHED_FIFO tick that woke 20 ms late while the counter of its
CPU rose by about as much was delayed by the machine, not by pickd.

`StealSampler` reads the counters every `period_s` in a thread of its own and answers how much
steal any CPU saw in a window of CLOCK_MONOTONIC time (the clock of pickd's records). The windows
are resolved to the sampling period (a sampler descheduled for a while widens them; the window
reported says so).
"""

from __future__ import annotations

import bisect
import os
import threading
import time

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def steal_ticks() -> list[int]:
    """Steal per CPU (clock ticks), from /proc/stat's `cpuN` lines; [] where the kernel has none."""
    out = []
    with open("/proc/stat") as f:
        for line in f:
            if not line.startswith("cpu"):
                break
            fields = line.split()
            if fields[0] != "cpu" and len(fields) > 8:
                out.append(int(fields[8]))
    return out


def steal_s() -> float:
    """All CPUs' steal since boot, s."""
    return sum(steal_ticks()) * TICK_S


class StealSampler:
    def __init__(self, period_s: float = 0.005, keep_s: float = 7200.0):
        self.period_s = period_s
        self._t_ns: list[int] = []
        self._ticks: list[list[int]] = []
        self._max = int(keep_s / period_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="steal-sampler", daemon=True)

    def __enter__(self) -> StealSampler:
        self._sample()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _sample(self) -> None:
        ticks = steal_ticks()
        self._t_ns.append(time.monotonic_ns())
        self._ticks.append(ticks)
        if len(self._t_ns) > self._max:
            del self._t_ns[: len(self._t_ns) // 2]
            del self._ticks[: len(self._ticks) // 2]

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()

    def in_window(self, t0_ns: int, t1_ns: int) -> tuple[float, float]:
        """(steal s on the CPU that saw most of it, the window's length s as sampled) over the
        samples enclosing [t0_ns, t1_ns]; (0, 0) outside what was sampled."""
        t, ticks = self._t_ns, self._ticks
        i = bisect.bisect_right(t, t0_ns) - 1
        j = bisect.bisect_left(t, t1_ns)
        if i < 0 or j >= len(t) or not ticks[i]:
            return 0.0, 0.0
        most = max(b - a for a, b in zip(ticks[i], ticks[j], strict=True))
        return most * TICK_S, (t[j] - t[i]) * 1e-9
