"""Stream-mode interpolation in the controller: positions in, feed-forward out.

Stream frames carry positions only (37 bytes fit 115200 baud at 200+ Hz). The controller keeps a
one-period buffer: when setpoint k arrives it applies setpoint k-1, with the central differences
v = (p_k - p_{k-2}) / 2T and a = (p_k - 2 p_{k-1} + p_{k-2}) / T^2, which are exact for the
piecewise-quadratic profiles of the paper's timing. The price is one period of latency.
"""

from __future__ import annotations

import numpy as np


class StreamInterpolator:
    def __init__(self, period_s: float):
        if not period_s > 0:
            raise ValueError(f"stream period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self._p: list[np.ndarray] = []

    def reset(self) -> None:
        self._p.clear()

    def push(self, position_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoint to apply now (one period old) and its velocity and acceleration."""
        p = np.asarray(position_rad, dtype=float)
        self._p = [p, p, p] if not self._p else [self._p[1], self._p[2], p]
        p0, p1, p2 = self._p
        T = self.period_s
        return p1, (p2 - p0) / (2 * T), (p2 - 2 * p1 + p0) / (T * T)
