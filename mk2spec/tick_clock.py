"""A drive's clock for the host's ticks: phase-locked to them while they come, running on alone
when they stop.

The host's tick (a CANopen SYNC with its counter; a tick frame on the serial stream) says "tick n
is now", at best: a tick is never early, only late (the host woke late, the frame waited on the
line or in a busy machine's queue). So the phase is the earliest arrival seen, as a PLL with a
one-sided detector would hold it: origin = min over ticks of (arrival - n T), allowed to creep
later by `creep` (s per s, a crystal's drift) so a drive whose clock runs faster than the host's
still follows it. Between ticks, and through a stall of the host that sends none, tick n is at
origin + n T on the drive's own clock: the buffer's rows keep their times (mk2spec.row_buffer).

Counters wrap (a SYNC counter 1..240, a frame's 16-bit tick): `unwrap` names the tick a counter
means as the one nearest the drive's own time with that remainder, so a gap of any length (the
host stalled a second; SYNCs lost) is counted from the drive's clock, not from the counters.
"""

from __future__ import annotations

import math

CREEP_S_PER_S = 50e-6


class TickClock:
    def __init__(self, period_s: float, modulus: int, offset: int = 0, creep: float = CREEP_S_PER_S):
        """`offset`: the counter of tick 0 (a SYNC counter counts 1..240: offset 1)."""
        if not period_s > 0 or modulus < 2:
            raise ValueError(f"tick clock: period {period_s} s, modulus {modulus}: expected > 0 and >= 2")
        self.period_s, self.modulus, self.offset, self.creep = period_s, modulus, offset, creep
        self.origin_s: float | None = None  # the time of tick 0 on the drive's clock
        self._seen_s = 0.0

    @property
    def locked(self) -> bool:
        return self.origin_s is not None

    def reset(self) -> None:
        self.origin_s = None

    def tick_at(self, t_s: float) -> float:
        """The host's tick at the drive's time t (fractional)."""
        return (t_s - self.origin_s) / self.period_s

    def time_of(self, tick: int) -> float:
        return self.origin_s + tick * self.period_s

    def unwrap(self, counter: int, t_s: float, behind: float | None = None) -> int:
        """The tick `counter` names: the one with that remainder from `behind` ticks before the
        drive's time t on (default: the nearest, within half the modulus)."""
        m = self.modulus
        base = math.floor(self.tick_at(t_s) - (m / 2 if behind is None else behind))
        return base + (counter - self.offset - base) % m

    def on_tick(self, counter: int, arrived_s: float) -> int:
        """A tick came in at `arrived_s`: its number, and the phase pulled to it if it was early."""
        if self.origin_s is None:
            self.origin_s, self._seen_s = arrived_s - (counter - self.offset) * self.period_s, arrived_s
            return counter - self.offset
        self.origin_s += self.creep * max(arrived_s - self._seen_s, 0.0)
        self._seen_s = arrived_s
        n = self.unwrap(counter, arrived_s)
        self.origin_s = min(self.origin_s, arrived_s - n * self.period_s)
        return n
