"""A drive's interpolation buffer: the future the host handed it, and a stop on its path when it
runs dry (CiA 402's interpolated position mode, an EPOS drive's FIFO; UR's servoj look-ahead).

The host writes rows [q, q', q''] (rad, rad/s, rad/s^2) at stamps t0 + k * step; a write replaces
every row from its first stamp on (so a host can send only the rows that are new, or replace the
future when it changes its mind). The drive samples the reference at its own time t on its own
clock: the row at or before t, carried forward by its velocity and acceleration (exact for the
constant-acceleration pieces of the paper's profiles, eqs. 11-12, 15-18).

Running dry is a stop on the path, not an extrapolation. The buffer's rows are samples of a path
in time: a reference that slows down along them stays on the path the planner proved free. With
sigma the buffer's own time (sigma' = 1 while it runs as planned) and x = sigma'^2, joint j's
acceleration is q'_j sigma'' + q''_j x; braking (sigma'' = -A) keeps it within the bound when

    |q'_j| A <= amax_j + u_j x    for every j, u_j = sign(q'_j) q''_j

(eq. 13's bound applied to the path's own parameter, the way TOPP-RA bounds s''): the greatest
deceleration at row k and speed x is A_k(x) = min_j (amax_j + u_j x) / |q'_j| (`brake_rate`),
larger at low speed where the plan itself was decelerating (u_j < 0: at x = 1 a row the plan
brakes through at the bound leaves no room, at x < 1 it does). Along the brake x falls by
2 step A per row. The greatest x from which the arm still stops before the last row, x_max(k), is
a backward pass from the last row (x = 0 there; `stop_room`); while x_max >= 1 the buffer runs as
planned; when a moving tail comes closer than that (the host stalled longer than it provided for),
the drive brakes along the rows at A_k(x), at rest by the last row at the latest, and reports
UNDERRUN. A tail at rest (the motion's end) never runs dry: the reference holds it.

The host's halt (`halt`: CiA 402's controlword bit 8 in interpolated position mode, the buffered
stream's H frame) is the same brake, asked for: from the row of the tick it names (or now, where
that row is past), at the greatest deceleration A_k(x) the bounds admit, on the rows' own path,
and no fault: at rest the buffer holds there (one row at rest) and takes rows again. An operator's
stop then lives in the drive, as the future does: the host's stop rows would need the link to
carry a whole new future at once (a record replaces the drive's rows from its tick on, and one
record alone ahead of a moving tail is a stop with no room), the drive holds it already. Rows
written while the brake runs are dropped and counted (`writes_in_halt`).

`brake_rows`: how many rows beyond each row a stop from the planned speed needs (the forward
pass), so the host can send that much more than the stall it means to ride through (the span),
and fill that much before a motion's start (the start's lead).

The start's gate (`start_need_s` > 0; the MK2's buffered stream, `STREAM ... START m`). A host that
stalls within a motion's lead leaves the drive holding the motion's first rows only: started on
time, it would run dry at low speed (UNDERRUN). So at the last row at rest before rows that move,
the drive waits while a stall of `start_need_s` from there would run its rows dry (the row that far
ahead not held, or its planned speed unable to stop before the last row): its own time slips
behind the clock (`slip_s`, whole steps), the rows keep their stamps, and the motion runs that much later
(a stall before the start delays it, as the drive paused). The slip is taken back at rest, where
every row from the buffer's time on is the same rest (and a late start's motion, `slip_back`, is
in): the rows between change nothing the arm does, so the next motion runs on the host's time again.
"""

from __future__ import annotations

import math

import numpy as np

REST_RAD_S = 1e-9  # a row slower than this is at rest
REST_RAD_S2 = 1e-9  # and at rest only while its acceleration is below this (a start's first row is not)


def rate_terms(rows: np.ndarray, amax_rad_s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p, r) per row and joint: A_kj(x) = p_kj + r_kj x (1/s^2); a joint at rest bounds nothing
    (p = inf, r = 0)."""
    d = amax_rad_s2.shape[0]
    v = np.abs(rows[:, d : 2 * d])
    u = np.sign(rows[:, d : 2 * d]) * rows[:, 2 * d :]
    moving = v > REST_RAD_S
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(moving, amax_rad_s2 / v, np.inf)
        r = np.where(moving, u / v, 0.0)
    return p, r


def brake_rate(p: np.ndarray, r: np.ndarray, x: float) -> float:
    """A_k(x) of one row's terms: the greatest deceleration at sigma'^2 = x."""
    return max(float(np.min(p + r * x)), 0.0)


def brake_step(
    p: np.ndarray, r: np.ndarray, sigma_s: float, rate: float, dt_s: float, end_s: float
) -> tuple[float, float, float]:
    """One step of the brake along the rows: from buffer time sigma at sigma' = rate, dt later at
    the greatest deceleration row k's terms (p, r) admit; (sigma, sigma', sigma'') after it."""
    accel = -min(brake_rate(p, r, rate * rate), 1e6)
    after = max(rate + accel * dt_s, 0.0)
    if after == 0.0 and dt_s > 0:
        accel = -rate / dt_s
    return min(sigma_s + 0.5 * (rate + after) * dt_s, end_s), after, accel


def brake_time_s(rows: np.ndarray, step_s: float, amax_rad_s2: np.ndarray, k: int, dt_s: float = 0.001) -> float:
    """How long the brake along `rows` (the drive's halt, RowBuffer.halt) takes from row k at the
    planned speed to rest, stepped as a drive steps it every `dt_s`: the host's figure of a pause's
    braking time (daemon/runtime/pause.py). The brake's path is the rows' own, so it is at rest by
    the last row at the latest."""
    p, r = rate_terms(rows, amax_rad_s2)
    sigma, rate, end_s, t = k * step_s, 1.0, (rows.shape[0] - 1) * step_s, 0.0
    while rate > 0.0:
        i = min(int(math.floor(sigma / step_s + 1e-9)), rows.shape[0] - 1)
        sigma, rate, _ = brake_step(p[i], r[i], sigma, rate, dt_s, end_s)
        t += dt_s
        if sigma >= end_s:
            break
    return t


def stop_room(rows: np.ndarray, step_s: float, amax_rad_s2: np.ndarray) -> np.ndarray:
    """x_max per row: the greatest sigma'^2 from which a brake along the rows stops by the last
    one (inf everywhere when the last row is at rest; capped once it reaches 1, since only
    whether the planned speed can still stop matters). Over a row x is taken at both ends and
    the smaller rate kept (A_k is concave in x): the pass never promises a stop the brake
    cannot make. Compiled (mk2spec.brake_kernel): a drive writes its rows every tick, and the
    pass in Python cost the in-process simulated drive ~0.3 ms a tick."""
    n = rows.shape[0]
    if n == 0:
        return np.zeros(0)
    d = amax_rad_s2.shape[0]
    if np.all(np.abs(rows[-1, d:]) <= REST_RAD_S):
        return np.full(n, np.inf)
    from mk2spec.brake_kernel import backward_stop_room  # compiled: once per write, every drive tick

    p, r = rate_terms(rows, amax_rad_s2)
    return backward_stop_room(p, r, float(step_s))


def brake_rows(rows: np.ndarray, step_s: float, amax_rad_s2: np.ndarray) -> np.ndarray:
    """Per row k, the rows beyond it a stop from the planned speed (x = 1 at row k) needs: the
    brake's forward pass (x falls by 2 step A per row, A also taken at the row's far end, as
    `stop_room` does). A stop that runs into the end at rest needs no more than the rest of the
    motion; at rest, one row. The host's side (a table per plan; compiled, mk2spec.brake_kernel:
    every row's brake is a loop of its own)."""
    from mk2spec.brake_kernel import forward_brake_rows

    n = rows.shape[0]
    if n < 2:
        return np.zeros(n, dtype=np.int64)
    p, r = rate_terms(rows, amax_rad_s2)
    return forward_brake_rows(p, r, float(step_s))


def rows_to_brake(rows: np.ndarray, step_s: float, amax_rad_s2: np.ndarray) -> float:
    """The longest stretch of the path (s of the buffer's time) a stop along it needs, from any
    row of `rows` at the planned speed: the look-ahead beyond the span a host must send."""
    if rows.shape[0] < 2:
        return 0.0
    return float(brake_rows(rows, step_s, amax_rad_s2).max() * step_s)


class RowBuffer:
    """The drive's side: rows in, a reference out at the drive's own time, an UNDERRUN stop on the
    rows' path when a moving tail comes too close. Holds at most `capacity` rows."""

    def __init__(self, amax_rad_s2: np.ndarray, capacity: int = 4096):
        from mk2spec.brake_kernel import warm_up

        warm_up()  # the backward pass compiled before the first write, not in a tick
        self.amax = np.asarray(amax_rad_s2, dtype=float)
        self.dof = self.amax.shape[0]
        self.capacity = capacity
        self.t0_s = 0.0
        self.step_s = 0.0
        self.rows = np.zeros((0, 3 * self.dof))
        self._terms = (np.zeros((0, self.dof)), np.zeros((0, self.dof)))  # rate_terms per row
        self._room2 = np.zeros(0)  # x_max = sigma'_max^2 per row (stop_room; inf: a tail at rest)
        self.overflows = 0  # rows refused: more than the capacity
        self.restarts = 0  # writes that did not join the rows held (a gap, another step)
        self.braking = False  # UNDERRUN: slowing along the rows
        self._sigma_s = 0.0
        self._sigma_rate = 1.0
        self._braked: tuple[float, tuple] | None = None  # the brake's last (time, reference)
        self.start_need_s = 0.0  # the start's gate: what a start from rest must hold (0: none)
        self.slip_s = 0.0  # the buffer's time behind the clock: the starts the gate held back
        self.start_holds = 0  # starts the gate held back
        self._late_start = False  # slipped back for a late start whose moving rows are not in yet
        self._halt_at_s: float | None = None  # the host's halt: the brake begins at this buffer time
        self.halting = False  # the host's halt, from its request until the brake is at rest
        self.halts = 0  # halts that braked the arm to rest
        self.writes_in_halt = 0  # writes dropped while a halt's brake ran
        self.halt_ended = False  # a halt came to rest since the owner last asked (take_halt_end)

    # --- the host's side ------------------------------------------------------------------------
    def write(self, first_stamp_s: float, step_s: float, rows: np.ndarray, now_s: float) -> None:
        """Replace the rows from `first_stamp_s` on with `rows`, `step_s` apart. Rows before now
        (but the one now is in) are dropped; beyond the capacity refused and counted."""
        rows = np.asarray(rows, dtype=float).reshape(-1, 3 * self.dof)
        if self.halting:
            self.writes_in_halt += 1
            return
        held = self.rows.shape[0]
        k = round((first_stamp_s - self.t0_s) / step_s) if held and step_s == self.step_s else -1
        if held and 0 <= k <= held and abs(self.t0_s + k * step_s - first_stamp_s) < 1e-6:
            merged = np.concatenate((self.rows[:k], rows))
        else:
            if held:
                self.restarts += 1
            self.t0_s, self.step_s, merged = float(first_stamp_s), float(step_s), rows
        past = int((now_s - self.slip_s - self.t0_s) / self.step_s) if merged.shape[0] else 0
        past = min(max(past, 0), max(merged.shape[0] - 1, 0))
        if past:
            merged = merged[past:]
            self.t0_s += past * self.step_s
        if merged.shape[0] > self.capacity:
            self.overflows += merged.shape[0] - self.capacity
            merged = merged[: self.capacity]
        self.rows = merged
        if self._late_start and not np.all(np.abs(rows[:, self.dof :]) <= REST_RAD_S):
            self._late_start = False  # the late start's motion is in
        self._terms = rate_terms(merged, self.amax)
        self._room2 = stop_room(merged, self.step_s, self.amax)

    @property
    def end_s(self) -> float:
        """The stamp of the last row held."""
        return self.t0_s + (self.rows.shape[0] - 1) * self.step_s

    def fill_s(self, now_s: float) -> float:
        """The future held (s) beyond the buffer's own time: 0 when the last row is at or before it."""
        return max(self.end_s - (now_s - self.slip_s), 0.0) if self.rows.shape[0] else 0.0

    def clear(self) -> None:
        self.rows = np.zeros((0, 3 * self.dof))
        self._terms = (np.zeros((0, self.dof)), np.zeros((0, self.dof)))
        self._room2 = np.zeros(0)
        self.braking = False
        self._braked = None
        self.slip_s = 0.0
        self._late_start = False
        self._halt_at_s = None
        self.halting = False
        self.halt_ended = False

    # --- the host's halt ------------------------------------------------------------------------
    def halt(self, at_s: float) -> bool:
        """Brake along the rows from buffer time `at_s` on (a stamp of the rows: the row of the
        host's tick that asked), at the bound, to rest, and hold there; no fault. False (nothing
        done) where there is nothing to brake: no rows, or a brake already running (an UNDERRUN,
        or a halt before)."""
        if not self.rows.shape[0] or self.braking or self.halting:
            return False
        self.halting, self._halt_at_s = True, float(at_s)
        return True

    def take_halt_end(self) -> bool:
        """Whether a halt came to rest since the last call (its owner then tells its record ring
        that the arm rests here: the rows beyond were never run)."""
        ended, self.halt_ended = self.halt_ended, False
        return ended

    def _rest_here(self, sigma_s: float) -> None:
        """The halt's brake at rest: the buffer becomes the one row where the arm stands, on the
        step grid of the rows it held, so the host's next rows join it."""
        k = self._index(sigma_s)
        q = self._at(sigma_s, 0.0, 0.0)[0]
        d = self.dof
        row = np.concatenate((q, np.zeros(2 * d)))[None, :]
        self.t0_s += k * self.step_s
        self.rows = row
        self._terms = rate_terms(row, self.amax)
        self._room2 = np.full(1, np.inf)
        self.braking, self.halting, self._halt_at_s, self._braked = False, False, None, None
        self.halts += 1
        self.halt_ended = True

    @property
    def slip_steps(self) -> int:
        """The slip in whole steps (ticks): how far behind the host's tick the rows run."""
        return round(self.slip_s / self.step_s) if self.step_s else 0

    def resting_at(self, now_s: float) -> np.ndarray | None:
        """Where the arm rests on a tail at rest at the clock's time (the rows from the buffer's
        time to their end all at rest): the position, else None (moving, braking, or rows ahead
        that move)."""
        if self.braking or not self.rows.shape[0] or self._room2[0] < np.inf:
            return None
        k = self._index(now_s - self.slip_s)
        d = self.dof
        if not np.all(np.abs(self.rows[k:, d:]) <= REST_RAD_S):
            return None
        return self.rows[k, :d].copy()

    def _resting(self, k: int) -> bool:
        d = self.dof
        row = self.rows[k]
        return bool(np.all(np.abs(row[d : 2 * d]) <= REST_RAD_S) and np.all(np.abs(row[2 * d :]) <= REST_RAD_S2))

    def _short_start(self, k: int, t_s: float) -> bool:
        """At the buffer's time t in row k: the last row at rest before rows that move, where a
        stall of start_need_s from now would run the rows dry: the row that far ahead is not held,
        or the planned speed there could not stop on the rows beyond it (x_max < 1)."""
        if self.start_need_s <= 0 or k + 1 >= self.rows.shape[0] or not self._resting(k):
            return False
        if self._resting(k + 1):
            return False
        ahead = int(math.floor((t_s + self.start_need_s - self.t0_s) / self.step_s + 1e-9))
        return ahead >= self.rows.shape[0] - 1 or self._room2[ahead] < 1.0

    def _hold(self, k: int, t_s: float, dt_s: float) -> bool:
        """The start's gate for the next dt: whether it holds the arm at rest in row k, the slip
        grown by it. Once it has held, it goes on to whole steps (the host's ticks name rows)."""
        short = self._short_start(k, t_s)
        steps = self.slip_s / self.step_s if self.step_s else 0.0
        whole = math.ceil(steps - 1e-6)
        if not short and (steps >= whole - 1e-6 or not self._resting(k)):
            return False
        if self.slip_s == 0.0:
            self.start_holds += 1
        slip = self.slip_s + dt_s
        if not short:
            slip = min(slip, whole * self.step_s)
        if abs(slip / self.step_s - round(slip / self.step_s)) <= 1e-6:
            slip = round(slip / self.step_s) * self.step_s
        self.slip_s = slip
        return True

    def slip_back(self, seconds: float) -> None:
        """A start that came late (firmware_sim.record_ring): the buffer's time goes back by
        `seconds`, and stays there until the start's moving rows are in."""
        self.slip_s += seconds
        self._late_start = True

    def _take_back_slip(self, k: int) -> None:
        """At rest with a slip: every row from here on the same rest (the tail the arm holds), so
        none of them moves the arm; the buffer's time rejoins the clock. Not while a late start's
        moving rows are still coming in (its records arrive one a tick)."""
        if self._late_start or not self._resting(k):
            return
        d = self.dof
        span = self.rows[k:]
        if np.all(np.abs(span[:, d:]) <= REST_RAD_S) and np.all(span[:, :d] == self.rows[k, :d]):
            self.slip_s = 0.0

    # --- the drive's side -----------------------------------------------------------------------
    def reference(self, now_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q', q'') at the drive's time `now_s`; `dt_s` since the last call (a brake steps on
        it). Starts the UNDERRUN brake when the rows left are fewer than a stop needs, and the
        host's halt's brake at its row."""
        if self.halting and not self.braking:
            t_s = now_s - self.slip_s
            k = self._index(t_s)
            if self._resting(k):  # a halt at rest (a via point, the start's gate): it stays here
                self._rest_here(t_s)
                return self._at(t_s, 1.0, 0.0)
            if t_s >= self._halt_at_s:  # the halt's row reached (or passed: the brake begins now)
                self.braking, self._sigma_rate = True, 1.0
                self._sigma_s = max(self._halt_at_s, t_s - dt_s)
                now_s, dt_s = t_s, t_s - self._sigma_s  # this step brakes from the halt's row on
        if not self.braking:
            t_s = now_s - self.slip_s
            k = self._index(t_s)
            if self._hold(k, t_s, dt_s):  # the buffer's time stands at rest while the clock runs
                return self._at(t_s, 1.0, 0.0)
            if self.slip_s > 0.0:
                self._take_back_slip(k)
                k = self._index(t_s := now_s - self.slip_s)
            now_s = t_s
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
        p, r = self._terms
        sigma, rate, accel = brake_step(p[k], r[k], self._sigma_s, self._sigma_rate, dt_s, self.end_s)
        self._sigma_s, self._sigma_rate = sigma, rate
        ref = self._at(sigma, rate, accel)
        self._braked = (now_s, ref)
        if rate == 0.0 and self.halting:
            self._rest_here(sigma)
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
