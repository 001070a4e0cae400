"""Executes a Trajectory tick by tick: the setpoint stream of each straight line, a hold at each
via point until the controller reports in-position (the settle the paper measured as ~0.2 s),
and a stop that decelerates along the current line within the profile's bounds.

On a drive that holds the future (`via_dwell_s`: the simulated MK2's buffer, the MK2 stream, CAN
in interpolated position mode), a via point is a dwell of that long on the plan's clock instead
(the paper's 0.2 s, the trajectory's `settle_s`, or the start's lead if longer): the next line's
rows go out while the arm rests there, behind rows at rest, so the drive holds them before the
line starts, as a run's start does (StreamingRuns.lead_ticks). Started when the arm came in
position, a line's first record replaced the hold two ticks ahead of a drive behind a slow link,
and a host late by a few ticks ran it dry (an UNDERRUN, docs/reliability.md). The drive then
starts the line on its own clock: in position or not, the host follows it (the following-error
check stands), and the time at a via point is the plan's.

Pure logic, no I/O: the loop gives it the time and the in-position flag, it gives back setpoints.
The setpoints of each line come from its SetpointTable (daemon.rt.table), computed when the plan
was made: a tick only looks up row round(tau / period).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from daemon.core.timing import Trajectory
from daemon.rt.table import SetpointTable, build_table


class Phase(StrEnum):
    SEGMENT = "segment"  # streaming a line
    SETTLE = "settle"  # holding a via point (or the goal) until in position
    STOPPING = "stopping"  # decelerating along the line after a stop request
    DONE = "done"


@dataclass(frozen=True)
class Setpoint:
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    segment: int  # 0-based
    phase: Phase
    # The rows after this one, one period apart ([q, q', q''] each; SegmentTable.packed), for a
    # controller that buffers them; None where what follows is not known (a hold, a stop)
    ahead: np.ndarray | None = None


class SettleTimeout(Exception):
    pass


class _Execution:
    """What both executors share: the trajectory, where in it the motion is, and its goal."""

    stop_row: int | None = None  # the row of the line a stop began from (None: at rest, or not known)

    def __init__(self, trajectory: Trajectory, settle_timeout_s: float = 2.0):
        if not trajectory.segments:
            raise ValueError("executor: the trajectory has no segment to execute")
        self.traj = trajectory
        self.settle_timeout_s = settle_timeout_s
        self.phase = Phase.SEGMENT
        self.segment = 0
        self.stopped = False  # ended by a stop rather than at the goal
        self._zero = np.zeros(trajectory.waypoints_rad.shape[1])

    @property
    def done(self) -> bool:
        return self.phase == Phase.DONE

    @property
    def goal_rad(self) -> np.ndarray:
        return self.traj.waypoints_rad[-1]

    handed_over_s: float | None = None

    def hand_over(self, segment: int, row: int, trajectory, table, now_s: float) -> str | None:
        """Why the motion cannot go on with another timing (Executor can)."""
        return "the controller runs the motion as it was uploaded (program mode)"


class Executor(_Execution):
    def __init__(
        self,
        trajectory: Trajectory,
        settle_timeout_s: float = 2.0,
        table: SetpointTable | None = None,
        period_s: float = 0.004,
        via_dwell_s: float | None = None,
    ):
        super().__init__(trajectory, settle_timeout_s)
        self.table = table if table is not None else build_table(trajectory, period_s)
        if len(self.table.segments) != len(trajectory.segments):
            raise ValueError(
                f"executor: the setpoint table has {len(self.table.segments)} segments, the trajectory "
                f"{len(trajectory.segments)}"
            )
        self._period_s = self.table.period_s
        self.segment_start_s = 0.0
        self.settle_start_s = 0.0
        self._stop: tuple[float, float, float, float] | None = None  # t0, s0, sd0, A
        self._stopped_at: np.ndarray | None = None  # where a stop on a curve came to rest
        self._via_dwell_s = via_dwell_s if via_dwell_s and self.table.ahead_rows else None
        self._next_start_s: float | None = None  # the dwell's end: the next line's start
        self._halt_at_rest: np.ndarray | None = None  # a stop at rest with moving rows handed on
        self._next: tuple[int, int, Trajectory, SetpointTable] | None = None  # hand_over's: segment, row, motion
        self.handed_over_s = None  # when the motion went on with a new timing

    def start(self, now_s: float) -> None:
        self.segment_start_s = now_s

    @property
    def reference_at_goal(self) -> bool:
        """The setpoints have reached the goal (the last line's profile is over)."""
        return self.segment == len(self.traj.segments) - 1 and self.phase in (Phase.SETTLE, Phase.DONE)

    @property
    def reference_end_s(self) -> float:
        """When the current line's reference reaches its end (its profile's duration after its
        start), on the tick's clock."""
        return self.segment_start_s + self.traj.segments[self.segment].duration_s

    def _waiting(self, seg, ticks_to_start: int) -> Setpoint:
        """A tick before the line's start: its first row (at rest: a motion starts from rest), and
        as the rows ahead that row again up to the start, then the line's own rows, so the drive's
        buffer holds the motion's beginning before it begins."""
        n = self.table.ahead_rows
        ahead = None
        if n:
            wait = min(ticks_to_start - 1, n)
            rest = seg.packed[:1].copy()
            rest[:, 2 * len(self._zero) :] = 0.0  # still: no acceleration yet
            ahead = np.concatenate((np.repeat(rest, wait, axis=0), seg.packed[: n - wait]))
        return Setpoint(seg.position_rad[0], self._zero, self._zero, self.segment, self.phase, ahead)

    def _hold(self, q: np.ndarray) -> Setpoint:
        return Setpoint(q, self._zero, self._zero, self.segment, self.phase)

    def _row(self, now_s: float) -> int:
        """The table row of this tick: elapsed whole periods since the line started."""
        return int(round((now_s - self.segment_start_s) / self._period_s))

    def hand_over(self, segment: int, row: int, trajectory, table: SetpointTable, now_s: float) -> str | None:
        """Go on with `trajectory` (its table `table`) from row `row` of line `segment`, whose state
        its first row is (daemon.core.retime.retime_under_way: the same path, timed again from
        there); until then the rows handed on ahead are this line's up to that row, then its.
        None, or why it cannot be done (a stop, another line, that row already streamed)."""
        if self.stopped or self.phase != Phase.SEGMENT:
            return f"the motion is {'stopping' if self.stopped else self.phase.value}"
        if segment != self.segment:
            return f"the motion is on line {self.segment + 1}, not {segment + 1}"
        k = self._row(now_s)
        if not k < row < self.table.segments[segment].rows:
            return f"row {row} of line {segment + 1} is past (at row {k} of {self.table.segments[segment].rows})"
        if len(table.segments) != len(trajectory.segments):
            raise ValueError("executor: the hand-over's table does not match its trajectory")
        self._next = (segment, row, trajectory, table)
        return None

    def _take_over(self, k: int) -> int:
        """At the hand-over's row: the new motion from its row 0; the row of this tick in it."""
        _, row, trajectory, table = self._next
        self.handed_over_s = self.segment_start_s + row * self._period_s
        self.traj, self.table, self._next = trajectory, table, None
        self.segment, self.segment_start_s = 0, self.handed_over_s
        return k - row

    def _window(self, seg, k: int) -> np.ndarray | None:
        """The rows after row k handed on: this line's, and the hand-over's motion's after its row."""
        n = self.table.ahead_rows
        if not n:
            return None
        if self._next is None or self._next[0] != self.segment:
            return seg.packed[k + 1 : k + 1 + n]
        row, new = self._next[1], self._next[3].segments[0].packed
        mine = seg.packed[k + 1 : row]
        return np.concatenate((mine, new[: n - len(mine)]))

    def step(self, now_s: float, in_position: bool) -> Setpoint:
        seg = self.table.segments[self.segment]
        if self.phase == Phase.SEGMENT:
            k = self._row(now_s)
            if self._next is not None and self._next[0] == self.segment and k >= self._next[1]:
                k, seg = self._take_over(k), self.table.segments[0]
            if k < 0:  # the start's lead (StreamingRuns.lead_ticks): at rest on row 0 until the start
                return self._waiting(seg, -k)
            if k < seg.rows:
                q, qd, qdd = seg.position_rad[k], seg.velocity_rad_s[k], seg.acceleration_rad_s2[k]
                return Setpoint(q, qd, qdd, self.segment, self.phase, self._window(seg, k))
            self.phase, self.settle_start_s = Phase.SETTLE, now_s
            if self._via_dwell_s is not None and self.segment + 1 < len(self.traj.segments):
                ticks = max(1, round(self._via_dwell_s / self._period_s))
                self._next_start_s = now_s + ticks * self._period_s
                return self.step(now_s, in_position)
            return self._hold(seg.end_rad)
        if self.phase == Phase.SETTLE and self._next_start_s is not None:
            ticks = round((self._next_start_s - now_s) / self._period_s)
            if ticks > 0:  # the dwell: at rest, the next line's rows handed on behind it
                return self._waiting(self.table.segments[self.segment + 1], ticks)
            self.segment += 1
            self.phase, self.segment_start_s, self._next_start_s = Phase.SEGMENT, self._next_start_s, None
            return self.step(now_s, in_position)
        if self.phase == Phase.SETTLE:
            if in_position:
                if self.segment + 1 == len(self.traj.segments):
                    self.phase = Phase.DONE
                    return self._hold(seg.end_rad)
                self.segment += 1
                self.phase, self.segment_start_s = Phase.SEGMENT, now_s
                return self.step(now_s, in_position)
            if now_s - self.settle_start_s > self.settle_timeout_s:
                raise SettleTimeout(
                    f"the arm did not come in position at waypoint {self.segment + 2} within "
                    f"{self.settle_timeout_s:.1f} s"
                )
            return self._hold(seg.end_rad)
        if self.phase == Phase.STOPPING and self._halt_at_rest is not None:
            self.phase = Phase.DONE  # one tick of the stop: the drive drops the rows it was handed
            return Setpoint(self._halt_at_rest, self._zero, self._zero, self.segment, Phase.STOPPING)
        if self.phase == Phase.STOPPING and seg.curve is not None:
            return self._curve_stop(seg, now_s)
        if self.phase == Phase.STOPPING:
            t0, s0, sd0, acc = self._stop
            tau = min(now_s - t0, sd0 / acc)
            s = s0 + sd0 * tau - 0.5 * acc * tau * tau
            sd = sd0 - acc * tau
            if sd <= 1e-12:
                self.phase = Phase.DONE
                return self._hold(seg.start_rad + s * seg.delta_rad)
            return Setpoint(
                seg.start_rad + s * seg.delta_rad, sd * seg.delta_rad, -acc * seg.delta_rad, self.segment, self.phase
            )
        return self._hold(self._last_position())

    def _curve_stop(self, seg, now_s: float) -> Setpoint:
        """One tick of a stop on a smooth motion's path: s'' at the bound every joint admits."""
        t_last, s, sd, dec = self._stop
        curve = seg.curve
        dt = now_s - t_last
        if dt > 0:  # the step at the rate admitted where it began, then the rate admitted here
            if sd - dec * dt <= 0.0:
                s, sd = min(s + 0.5 * sd * sd / dec, curve.length), 0.0
            else:
                s, sd = min(s + sd * dt - 0.5 * dec * dt * dt, curve.length), sd - dec * dt
            dec = curve.deceleration(s, sd * sd)
            self._stop = (now_s, s, sd, dec)
        q, qd, qdd = curve.point(s, sd, -dec if sd > 0 else 0.0)
        if sd <= 1e-12:
            self.phase = Phase.DONE
            self._stopped_at = q
            return self._hold(q)
        return Setpoint(q, qd, qdd, self.segment, self.phase)

    def _last_position(self) -> np.ndarray:
        seg = self.table.segments[self.segment]
        if seg.curve is not None and self._stop is not None:
            return self._stopped_at if self._stopped_at is not None else seg.curve.point(self._stop[1], 0.0, 0.0)[0]
        if self._stop is not None:
            t0, s0, sd0, acc = self._stop
            return seg.start_rad + (s0 + 0.5 * sd0 * sd0 / acc) * seg.delta_rad
        return seg.end_rad

    def stop(self, now_s: float) -> None:
        """Decelerate along the current line at its path acceleration (within every joint's bound,
        eq. 23) and hold where the arm comes to rest. At a via point the arm is already at rest.
        A hand-over not yet reached is dropped (the drive's rows beyond it are the same path)."""
        self.stopped, self._next = True, None
        if self.phase == Phase.SEGMENT:
            seg = self.table.segments[self.segment]
            k = self._row(now_s)  # the row this tick streamed (the stop starts from its s, s')
            if k >= seg.rows:  # reached the end of the line
                self.phase = Phase.DONE
                return
            if k < 0 and self.table.ahead_rows:  # the start's lead: the drive holds the line ahead
                self._halt_at_rest = seg.start_rad
            k = max(k, 0)
            self.stop_row = k
            s, sd = float(seg.s[k]), float(seg.sd_1_s[k])
            self._stop = (now_s, s, sd, seg.path_acceleration_1_s2)
            if seg.curve is not None:  # a smooth motion: its own path, from this tick's s and s'
                self._stop = (now_s, s, sd, seg.curve.deceleration(s, sd * sd))
            self.phase = Phase.STOPPING if sd > 1e-12 or self._halt_at_rest is not None else Phase.DONE
        elif self.phase == Phase.SETTLE and self._next_start_s is not None:
            self._halt_at_rest = self.table.segments[self.segment].end_rad  # in a dwell: the next line ahead
            self.phase, self._next_start_s = Phase.STOPPING, None
        elif self.phase == Phase.SETTLE:
            self.phase = Phase.DONE


class ProgramExecutor(_Execution):
    """Follows a trajectory the controller runs on its own (a program-mode HAL, the paper's MK2
    way): nothing is streamed; each tick turns the controller's reported progress into the
    reference of the moment (for the record, the status and the following-error check).

    Same surface as Executor (phase, segment, done, stopped, goal_rad, stop), so the supervisor
    treats both alike; the settle at each via point is the controller's."""

    def start(self, now_s: float) -> None:
        pass  # the controller starts it once the program is up

    _stopped_s = 0.0  # when the stop was sent (stop())

    def follow(self, now_s: float, state) -> Setpoint:
        """The reference the controller follows now, from its last reported state."""
        progress = None if state is None else state.program
        if self.stopped and state is None:
            # Stopped with the link gone: nothing more to follow; the controller's own host
            # watchdog brings the arm to rest on its line.
            self.phase = Phase.DONE
        if progress is not None:
            self.segment = min(progress.segment, len(self.traj.segments) - 1)
            if progress.finished:
                self.phase = Phase.DONE
            elif self.stopped and self.phase != Phase.DONE:
                # A stop is bounded too: a controller that never reports rest ends the run in a
                # fault rather than keeping it (and the arm's state) open for ever. The bound counts
                # from the stop or from the end of an upload it cut short (nothing moved meanwhile).
                if progress.uploading:
                    self._stopped_s = now_s
                elif now_s - self._stopped_s > self.settle_timeout_s:
                    self.phase = Phase.DONE
                    raise SettleTimeout(
                        f"the controller did not report the arm at rest within {self.settle_timeout_s:.1f} s "
                        "of the stop"
                    )
            elif progress.started_ns is not None and not self.stopped:
                elapsed = now_s - progress.started_ns * 1e-9
                limit = self.traj.motion_time_s + self.settle_timeout_s * len(self.traj.segments)
                if elapsed > limit:
                    raise SettleTimeout(
                        f"the controller did not finish the motion within {limit:.1f} s (at segment {self.segment + 1})"
                    )
        seg = self.traj.segments[self.segment]
        if state is not None and state.reference_rad is not None and not self.done:
            return Setpoint(state.reference_rad, self._zero, self._zero, self.segment, self.phase)
        hold = seg.start_rad if progress is None or progress.started_ns is None else seg.end_rad
        if self.stopped and state is not None:
            hold = state.position_rad
        return Setpoint(hold, self._zero, self._zero, self.segment, self.phase)

    def stop(self, now_s: float) -> None:
        """The supervisor sends the controller its stop (Hardware.stop_trajectory); the motion
        is done once the controller reports rest."""
        self.stopped, self._stopped_s = True, now_s
        if self.phase != Phase.DONE:
            self.phase = Phase.STOPPING
