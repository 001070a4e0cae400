"""The controller's clock, as the host reads it from the program-mode state frames: 24-bit
milliseconds on the wire, unwrapped, and carried onto the daemon's monotonic clock by the offset
of the least-delayed answer (a frame's arrival less its own time on the wire); and the arm's
velocity from two successive frames on that clock."""

from __future__ import annotations

import numpy as np

from mk2spec import protocol as wire


class ControllerClock:
    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new controller: its clock starts anew."""
        self._wraps = 0
        self._last_raw: int | None = None
        self.offset_s: float | None = None  # host monotonic - controller clock

    def observe(self, raw_ms: int, received_s: float, frame_s: float) -> float:
        """A frame stamped `raw_ms`, received (its last byte) at host time `received_s`: the
        controller's clock in seconds, unwrapped; the offset kept is the smallest seen (the frame
        that waited least on its way)."""
        if self._last_raw is not None and raw_ms < self._last_raw - wire.MS_WRAP // 2:
            self._wraps += 1
        self._last_raw = raw_ms
        clock_s = (self._wraps * wire.MS_WRAP + raw_ms) / 1000.0
        offset = received_s - frame_s - clock_s
        self.offset_s = offset if self.offset_s is None else min(self.offset_s, offset)
        return clock_s

    def to_ns(self, clock_s: float) -> int:
        """A time on the controller's clock as the daemon's monotonic ns."""
        return int((clock_s + self.offset_s) * 1e9)


def stamp_s(clock_s: float, clock_ms: int, stamp_ms: int) -> float:
    """A stamp a frame carries (24-bit ms, at or before the frame's own clock) on the unwrapped clock."""
    return clock_s - ((clock_ms - stamp_ms) % wire.MS_WRAP) / 1000.0


class FrameVelocity:
    """The arm's velocity from the last two frames' positions and clocks (the last one kept
    while the controller's clock stands still between two frames)."""

    def __init__(self, dof: int) -> None:
        self._dof = dof
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[float, np.ndarray] | None = None
        self._velocity = np.zeros(self._dof)

    def update(self, clock_s: float, q: np.ndarray) -> np.ndarray:
        prev = self._prev
        if prev is not None and clock_s > prev[0]:
            self._velocity = (q - prev[1]) / (clock_s - prev[0])
        elif prev is None:
            self._velocity = np.zeros(self._dof)
        self._prev = (clock_s, q)
        return self._velocity
