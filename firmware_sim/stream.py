"""Stream-mode interpolation in the controller: positions in, feed-forward out.

Stream frames carry positions only (37 bytes fit 115200 baud at 200+ Hz). The controller keeps a
one-period buffer: when sample k arrives it applies sample k-1, with the velocity and acceleration
of the parabola through samples k-2, k-1, k, which is exact for the piecewise-quadratic profiles
of the paper's timing. The samples are h1 and h2 apart: one period each, or more where the host
skipped ticks (its sequence numbers count ticks, so the gap says by how many):

    d1 = (p_{k-1} - p_{k-2}) / h1, d2 = (p_k - p_{k-1}) / h2
    v = (h1 d2 + h2 d1) / (h1 + h2), a = 2 (d2 - d1) / (h1 + h2)

(with h1 = h2 = T: the central differences (p_k - p_{k-2}) / 2T and (p_k - 2 p_{k-1} + p_{k-2}) / T^2).
The price is one period of latency.
"""

from __future__ import annotations

import numpy as np


class StreamInterpolator:
    def __init__(self, period_s: float):
        if not period_s > 0:
            raise ValueError(f"stream period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self._p: list[np.ndarray] = []
        self._h = (period_s, period_s)

    def reset(self) -> None:
        self._p.clear()

    def push(self, position_rad: np.ndarray, periods: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample to apply now (the previous one) and its velocity and acceleration;
        `periods`: how many stream periods after the previous sample this one was taken."""
        p = np.asarray(position_rad, dtype=float)
        if not self._p:
            self._p, self._h = [p, p, p], (self.period_s, self.period_s)
        else:
            self._p, self._h = [self._p[1], self._p[2], p], (self._h[1], periods * self.period_s)
        p0, p1, p2 = self._p
        h1, h2 = self._h
        d1, d2 = (p1 - p0) / h1, (p2 - p1) / h2
        return p1, (h1 * d2 + h2 * d1) / (h1 + h2), 2.0 * (d2 - d1) / (h1 + h2)
