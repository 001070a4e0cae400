"""The simulated arm's own truth, for benchmarks: what the links did, not what a host sampled.

    python -m firmware_sim --pty --trace ARM.f64 ...

Every physics step appends one row of float64: the step's time on the machine's monotonic clock
(CLOCK_MONOTONIC, s; the clock every process here reads, so a benchmark cuts a run out of it by
its own times) and the links' angles theta (rad). The rows go out in blocks of `BLOCK_ROWS`
(50 ms at 1 kHz), so a reader waits that long after a motion for its last rows.
bench/stall.py compares a stalled run's trace with an unstalled one's: a host stall within the
span must leave what the arm does unchanged, whatever the host's samples of it show.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

BLOCK_ROWS = 50


class ArmTrace:
    """Rows (monotonic s, theta rad...) to `path`. `origin_s()` is the monotonic time of the
    model's t = 0 (known once its owner's clock starts); steps before it are not written."""

    def __init__(self, path: str, dof: int, origin_s: Callable[[], float | None]):
        self._file = open(path, "ab")  # noqa: SIM115 - held for the process's life, closed by close()
        self._origin_s = origin_s
        self._rows = np.empty((BLOCK_ROWS, 1 + dof))
        self._n = 0

    def add(self, t_s: float, theta_rad: np.ndarray) -> None:
        origin = self._origin_s()
        if origin is None or self._file is None:
            return
        self._rows[self._n, 0] = origin + t_s
        self._rows[self._n, 1:] = theta_rad
        self._n += 1
        if self._n == BLOCK_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._n and self._file is not None:
            self._file.write(self._rows[: self._n].tobytes())
            self._file.flush()
            self._n = 0

    def close(self) -> None:
        """The rows held go out; steps after this are not written."""
        if self._file is not None:
            self.flush()
            self._file.close()
            self._file = None


def read_trace(path: str, dof: int, from_s: float = -np.inf, to_s: float = np.inf) -> np.ndarray:
    """The rows of a trace between two monotonic times: (n, 1 + dof)."""
    rows = np.fromfile(path, dtype=np.float64)
    rows = rows[: len(rows) // (1 + dof) * (1 + dof)].reshape(-1, 1 + dof)
    keep = (rows[:, 0] >= from_s) & (rows[:, 0] <= to_s)
    return rows[keep]
