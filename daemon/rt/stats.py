"""Tick timing figures over a whole run of the loop: fixed-bin histograms (1 us bins up to 50 ms,
then one overflow bin), so p99 and max cover every tick since the start at O(1) per tick."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BIN_NS = 1_000
BINS = 50_000


@dataclass(frozen=True)
class LoopFigures:
    ticks: int
    overruns: int
    missed_deadlines: int
    dropped_samples: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    work_p50_us: float
    work_p99_us: float
    work_max_us: float


class TickStats:
    def __init__(self):
        self.lateness = np.zeros(BINS + 1, dtype=np.int64)
        self.work = np.zeros(BINS + 1, dtype=np.int64)
        self.max_lateness_ns = 0
        self.max_work_ns = 0
        self.counters = (0, 0, 0, 0)  # ticks, missed, overruns, dropped: the real-time side's own counts

    def add(self, lateness_ns: int, work_ns: int) -> None:
        self.lateness[min(max(lateness_ns, 0) // BIN_NS, BINS)] += 1
        self.work[min(max(work_ns, 0) // BIN_NS, BINS)] += 1
        if lateness_ns > self.max_lateness_ns:
            self.max_lateness_ns = lateness_ns
        if work_ns > self.max_work_ns:
            self.max_work_ns = work_ns

    @staticmethod
    def _percentile_us(hist: np.ndarray, q: float) -> float:
        total = int(hist.sum())
        if total == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(hist), q * total, side="left"))
        return (k + 1) * BIN_NS / 1000.0  # the bin's upper edge: never optimistic

    def figures(self) -> LoopFigures:
        ticks, missed, overruns, dropped = self.counters
        p = self._percentile_us
        return LoopFigures(
            ticks,
            overruns,
            missed,
            dropped,
            p(self.lateness, 0.5),
            p(self.lateness, 0.99),
            self.max_lateness_ns / 1000.0,
            p(self.work, 0.5),
            p(self.work, 0.99),
            self.max_work_ns / 1000.0,
        )
