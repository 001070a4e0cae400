"""A drive's interpolation buffer: the future the host handed it, and a stop on its path when it
runs dry (CiA 402's interpolated position mode, an EPOS drive's FIFO; UR's servoj look-ahead).

The host writes rows [q, q', q''] (rad, rad/s, rad/s^2) at stamps t0 + k * step; a write replaces
every row from its first stamp on (so a host can send only the rows that are new, or replace the
future when it changes its mind). The drive samples the reference at its own time t on its own
clock: the row at or before t, carried forward by its velocity and acceleration (exact for the
constant-acceleration pieces of the paper's profiles, eqs. 11-12, 15-18).

Running dry is a stop on the path, not an extrapolation. The buffer's rows are samples of a path
in time: a reference that slows down along them stays on the path the planner proved free. With
sigma the buffer's own time (sigma' = 1 while it runs as planned), joint j's acceleration is
q'_j sigma'' + q''_j sigma'^2; braking (sigma'' = -A) keeps it within the bound when

    |q'_j| A <= amax_j + min(u_j, 0)    for every j, u_j = sign(q'_j) q''_j,

for every sigma' in [0, 1] (`brake_rates`: A per row, eq. 13's bound applied to the path's own
parameter). The greatest sigma' from which the arm still stops before the last row is then
sigma'_max(k)^2 = 2 step sum_{i >= k} A_i (a reverse cumulative sum, computed once per write).
While sigma'_max >= 1 the buffer runs as planned; when a moving tail comes closer than that (the
host stalled longer than it provided for), the drive brakes along the rows at the greatest A each
row admits, at rest by the last row at the latest, and reports UNDERRUN. A tail at rest (the motion's end) never
runs dry: the reference holds it.

`rows_to_brake`: how much of the path beyond now that stop needs from each row, so the host can
send that much more than the stall it means to ride through (the span).
"""

from __future__ import annotations

import math

import numpy as np

REST_RAD_S = 1e-9  # a row slower than this is at rest


def brake_rates(rows: np.ndarray, amax_rad_s2: np.ndarray) -> np.ndarray:
    """A_k (1/s^2): the deceleration of the buffer's own time every joint's bound admits at row k,
    for any sigma' <= 1 (the module docstring's inequality). inf where the arm is at rest."""
    d = amax_rad_s2.shape[0]
    v = np.abs(rows[:, d : 2 * d])
    u = np.sign(rows[:, d : 2 * d]) * rows[:, 2 * d :]
    room = np.maximum(amax_rad_s2 + np.minimum(u, 0.0), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(v > REST_RAD_S, room / v, np.inf)
    return rate.min(axis=1)


def rows_to_brake(rows: np.ndarray, step_s: float, amax_rad_s2: np.ndarray) -> float:
    """The longest stretch of the path (s of the buffer's time) a stop along it needs, from any
    row of `rows` at the planned speed: the look-ahead beyond the span a host must send. A stop
    from row k needs rows k..k+L with 2 step sum A_i >= 1; rows that run into the end at rest
    need no more than the rest of the motion."""
    n = rows.shape[0]
    if n < 2:
        return 0.0
    rates = np.minimum(brake_rates(rows, amax_rad_s2), 1.0 / step_s**2)  # at rest: one row stops it
    prefix = np.concatenate(([0.0], np.cumsum(2.0 * step_s * rates)))
    ends = np.searchsorted(prefix, prefix[:-1] + 1.0, side="left")  # first index where the sum >= 1
    need = np.minimum(ends, n) - np.arange(n)
    return float(need.max() * step_s)


class RowBuffer:
    """The drive's side: rows in, a reference out at the drive's own time, an UNDERRUN stop on the
    rows' path when a moving tail comes too close. Holds at most `capacity` rows."""

    def __init__(self, amax_rad_s2: np.ndarray, capacity: int = 4096):
        self.amax = np.asarray(amax_rad_s2, dtype=float)
        self.dof = self.amax.shape[0]
        self.capacity = capacity
        self.t0_s = 0.0
        self.step_s = 0.0
        self.rows = np.zeros((0, 3 * self.dof))
        self._rates = np.zeros(0)  # brake_rates per row
        self._room2 = np.zeros(0)  # sigma'_max^2 per row (inf: a tail at rest)
        self.overflows = 0  # rows refused: more than the capacity
        self.restarts = 0  # writes that did not join the rows held (a gap, another step)
        self.braking = False  # UNDERRUN: slowing along the rows
        self._sigma_s = 0.0
        self._sigma_rate = 1.0
        self._braked: tuple[float, tuple] | None = None  # the brake's last (time, reference)

    # --- the host's side ------------------------------------------------------------------------
    def write(self, first_stamp_s: float, step_s: float, rows: np.ndarray, now_s: float) -> None:
        """Replace the rows from `first_stamp_s` on with `rows`, `step_s` apart. Rows before now
        (but the one now is in) are dropped; beyond the capacity refused and counted."""
        rows = np.asarray(rows, dtype=float).reshape(-1, 3 * self.dof)
        held = self.rows.shape[0]
        k = round((first_stamp_s - self.t0_s) / step_s) if held and step_s == self.step_s else -1
        if held and 0 <= k <= held and abs(self.t0_s + k * step_s - first_stamp_s) < 1e-6:
            merged = np.concatenate((self.rows[:k], rows))
        else:
            if held:
                self.restarts += 1
            self.t0_s, self.step_s, merged = float(first_stamp_s), float(step_s), rows
        past = int((now_s - self.t0_s) / self.step_s) if merged.shape[0] else 0
        past = min(max(past, 0), max(merged.shape[0] - 1, 0))
        if past:
            merged = merged[past:]
            self.t0_s += past * self.step_s
        if merged.shape[0] > self.capacity:
            self.overflows += merged.shape[0] - self.capacity
            merged = merged[: self.capacity]
        self.rows = merged
        self._rates = brake_rates(merged, self.amax) if merged.shape[0] else np.zeros(0)
        self._room2 = self._room(merged)

    def _room(self, rows: np.ndarray) -> np.ndarray:
        n = rows.shape[0]
        if n == 0:
            return np.zeros(0)
        d = self.dof
        tail = rows[-1]
        if np.all(np.abs(tail[d:]) <= REST_RAD_S):
            return np.full(n, np.inf)
        gain = 2.0 * self.step_s * self._rates[:-1]  # braking from row i to i + 1
        return np.concatenate((np.cumsum(gain[::-1])[::-1], [0.0]))

    @property
    def end_s(self) -> float:
        """The stamp of the last row held."""
        return self.t0_s + (self.rows.shape[0] - 1) * self.step_s

    def fill_s(self, now_s: float) -> float:
        """The future held (s): 0 when the last row is at or before now."""
        return max(self.end_s - now_s, 0.0) if self.rows.shape[0] else 0.0

    def clear(self) -> None:
        self.rows = np.zeros((0, 3 * self.dof))
        self._rates = np.zeros(0)
        self._room2 = np.zeros(0)
        self.braking = False
        self._braked = None

    # --- the drive's side -----------------------------------------------------------------------
    def reference(self, now_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q', q'') at the drive's time `now_s`; `dt_s` since the last call (a brake steps on
        it). Starts the UNDERRUN brake when the rows left are fewer than a stop needs."""
        if not self.braking:
            k = self._index(now_s)
            # The room left from now (room2 at this row less what the part of it already run gave):
            # the brake begins while sigma' = 1 is still within reach of the rows left. (Judged a
            # row early instead, a moving tail one row ahead was a stop even from a crawl: a
            # motion's first record, 2 ticks ahead on a line that carries one a tick, was UNDERRUN.)
            room = self._room2[k]
            if room < np.inf and k + 1 < len(self._room2):
                passed = min(max((now_s - (self.t0_s + k * self.step_s)) / self.step_s, 0.0), 1.0)
                room -= passed * (room - self._room2[k + 1])
            if room < 1.0 and now_s >= self.t0_s:
                self.braking, self._sigma_s, self._sigma_rate = True, now_s - dt_s, 1.0
            else:
                return self._at(now_s, 1.0, 0.0)
        if self._braked is not None and now_s <= self._braked[0]:
            return self._braked[1]  # asked again at the same instant: one step of the brake per dt
        # The greatest deceleration the bounds admit at this row (the one room2 was summed from):
        # at rest by the last row at the latest, sooner where the rows leave more room.
        k = self._index(self._sigma_s)
        accel = -min(self._rates[k], 1e6)
        rate = max(self._sigma_rate + accel * dt_s, 0.0)
        if rate == 0.0 and dt_s > 0:
            accel = -self._sigma_rate / dt_s
        sigma = min(self._sigma_s + 0.5 * (self._sigma_rate + rate) * dt_s, self.end_s)
        self._sigma_s, self._sigma_rate = sigma, rate
        ref = self._at(sigma, rate, accel)
        self._braked = (now_s, ref)
        return ref

    def _index(self, t_s: float) -> int:
        k = int(math.floor((t_s - self.t0_s) / self.step_s + 1e-9)) if self.step_s else 0
        return min(max(k, 0), self.rows.shape[0] - 1)

    def _at(self, sigma_s: float, rate: float, accel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows' path at buffer time sigma, moving along it at sigma' = rate, sigma'' = accel."""
        d = self.dof
        k = self._index(sigma_s)
        row = self.rows[k]
        q0, v0, a0 = row[:d], row[d : 2 * d], row[2 * d :]
        tau = sigma_s - (self.t0_s + k * self.step_s)
        if k == self.rows.shape[0] - 1 and tau > 0:
            if self._room2[k] == np.inf:  # the end at rest: hold it
                return q0, np.zeros(d), np.zeros(d)
            tau = 0.0  # a moving tail reached: the brake has stopped here
        tau = max(tau, 0.0)
        dq = v0 + a0 * tau
        return q0 + v0 * tau + 0.5 * a0 * tau * tau, dq * rate, dq * accel + a0 * rate * rate

    @property
    def at_rest(self) -> bool:
        """Braked to a standstill (UNDERRUN over), or not braking."""
        return not self.braking or self._sigma_rate == 0.0
