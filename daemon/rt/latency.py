"""The CPU's wake-up latency held down while the real-time process runs: a PM QoS request through
/dev/cpu_dma_latency (the kernel keeps every CPU out of deep idle states while the file is open
with a value written; cyclictest and tuned's latency-performance profile do the same). On this
machine kind it cut a bare real-time sleeper's idle p99 wake-up from ~2.8 ms to 0.2-1.4 ms, but
not its misses (docs/execution.md, "Cart-side tuning"). Needs write access to the device (root or
a udev rule); without it pickd runs as before and says so in status and the log."""

from __future__ import annotations

import os
import struct

DEVICE = "/dev/cpu_dma_latency"


class CpuLatencyHold:
    """Holds the request for as long as the object lives (the descriptor stays open)."""

    def __init__(self, latency_us: int = 0, device: str = DEVICE):
        self._fd: int | None = None
        try:
            fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            self.describe = f"not held ({exc.strerror or exc})"
            return
        try:
            os.write(fd, struct.pack("=i", latency_us))
        except OSError as exc:
            os.close(fd)
            self.describe = f"not held ({exc.strerror or exc})"
            return
        self._fd = fd
        self.describe = f"held at {latency_us} us"

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
