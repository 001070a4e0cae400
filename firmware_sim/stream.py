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

When a sample applies (`SlotSchedule`): on the stream's regular schedule, not at its jittery
arrival, so the host's and the link's jitter do not reach the reference.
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


class SlotSchedule:
    """The time each stream sample applies at: the stream's regular schedule, not its jittery
    arrival.

    Samples are applied every period T from the first one on (the interpolation buffer absorbs
    the host's and the line's jitter). The schedule never runs ahead of the arrivals: a sample
    that comes early pulls it back (else a late first one would add its lateness to every
    setpoint's latency for the whole motion). When a sample arrives more than two periods late
    (the host stalled), the schedule restarts from that sample. Sample k-1 (the one the
    interpolator hands out when k arrives) applies one period after its own slot.

    `restart_periods`: how late (in periods) a sample may come before the schedule restarts from it.
    Two for the serial stream, whose sequence numbers wrap every 256 ticks. A CANopen drive keeps its
    schedule longer (the SYNC counter tells the periods between two SYNCs; later than its SYNC
    watchdog it has faulted anyway): a SYNC that was sent on time but read late (the simulated
    drives' process not scheduled) then still applies on the host's schedule, as it does on a
    drive that is never kept from its input. `slot` is the last sample's own slot."""

    def __init__(self, period_s: float, restart_periods: float = 2.0):
        self.period_s = period_s
        self.restart_periods = restart_periods
        self._schedule: float | None = None
        self._prev_slot: float | None = None
        self.slot: float | None = None

    def reset(self) -> None:
        self._schedule = self._prev_slot = self.slot = None

    def applies_at(self, arrived_s: float, periods: int = 1) -> float:
        T = self.period_s
        due = None if self._schedule is None else self._schedule + periods * T
        if due is None or arrived_s - due > self.restart_periods * T:
            self._schedule = arrived_s
        else:
            self._schedule = min(due, arrived_s)
        slot = self.slot = self._schedule
        applies = slot if self._prev_slot is None else min(slot, self._prev_slot + T)
        self._prev_slot = slot
        return applies
