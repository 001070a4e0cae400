"""How the tick drives a motion, one strategy per kind of hardware:

- `StreamingRuns` (a hardware with a setpoint sink): every tick takes its row of the run's
  setpoint table (or the hold position) and writes it, with the look-ahead rows the sink holds;
  the run has arrived when its setpoints are at the goal and the measured arm within the band.
- `ProgramRuns` (a hardware with a trajectory queue, the MK2 in program mode): the whole motion
  goes to the controller at the start (limits checked there, before anything is sent); each tick
  reads the latest polled state, whose reference is what the controller was to follow at the
  instant of the sample, and whose progress stamps say when the motion started and arrived.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from daemon.rt import messages as m
from daemon.rt.executor import Executor, Phase, ProgramExecutor, Setpoint, SettleTimeout
from daemon.rt.steps import RtRun, goal_counts
from hal import HardwareError, JointCommand, JointState, Lifecycle, LimitViolation

if TYPE_CHECKING:
    from daemon.rt.controller import RtController


class StreamingRuns:
    reports_end = True  # the stop until at rest was seen every period

    def __init__(self, ctrl: RtController):
        self._ctrl = ctrl
        sink = ctrl.hal.setpoint_sink
        self._takes_ahead = sink is not None and sink.takes_ahead
        self._period_ns = int(round(ctrl.settings.period_s * 1e9))
        # no more rows than the controller's buffer holds (a table's span and stop beyond it)
        self._ahead_max = int(sink.span_s / ctrl.settings.period_s) if self._takes_ahead else 0
        self._sink = sink
        self._line: tuple | None = None  # the run, line and start of the line last reported

    def lead_ticks(self, rows: int) -> int:
        """How long a motion from rest waits at its start while the link fills the drive's buffer
        with `rows` of it (SetpointSink.fill_ticks; a table's `lead_rows`: a stall of the span from
        the motion's very start then ends with the brake the arm needs held, as one later on
        does). 0 where a write carries the whole window (the simulated controller) or nothing is
        buffered. A stall within the lead itself may find the drive holding the motion's first
        records only: it runs dry at low speed, an UNDERRUN stop on the path (docs/execution.md)."""
        if not self._takes_ahead or rows <= 0:
            return 0
        return self._sink.fill_ticks(min(rows, self._ahead_max))

    def make(self, cmd: m.Execute, now_ns: int) -> RtRun:
        ctrl = self._ctrl
        buffered = cmd.table is not None and cmd.table.ahead_rows > 0
        lead = self.lead_ticks(cmd.table.lead_rows) if buffered else 0
        # A drive that holds the future: each via point a dwell on the plan's clock, the next line
        # handed on during it (daemon/rt/executor.py)
        dwell = max(cmd.trajectory.settle_s, lead * ctrl.settings.period_s) if buffered else None
        ex = Executor(cmd.trajectory, ctrl.settings.settle_timeout_s, table=cmd.table, via_dwell_s=dwell)
        start_ns = now_ns + lead * self._period_ns
        ex.start(start_ns * 1e-9)
        return RtRun(cmd.run_id, cmd.plan_id, ex, goal_counts(ctrl.profile, cmd.trajectory), start_ns)

    def begin(self, run: RtRun, cmd: m.Execute) -> None:
        """Nothing: the run's first row goes out with this tick's write."""

    def setpoint(self, run: RtRun, now_ns: int) -> Setpoint:
        ctrl = self._ctrl
        in_position = ctrl.last_state.in_position if ctrl.last_state else False
        ex = run.executor
        try:
            sp = ex.step(now_ns * 1e-9, in_position)
        except SettleTimeout as exc:
            ctrl.fault(str(exc))
            sp = ex.step(now_ns * 1e-9, False)
        line = (run.run_id, ex.segment, ex.segment_start_s)
        if line != self._line:  # where each line starts on the tick's clock (a hand-over's row is counted from it)
            self._line = line
            if ex.handed_over_s is not None and ex.handed_over_s == ex.segment_start_s:
                ctrl.event("handed_over", run_id=run.run_id, at_ns=int(round(ex.handed_over_s * 1e9)))
            ctrl.event(
                "line_started", run_id=run.run_id, segment=ex.segment, start_ns=int(round(ex.segment_start_s * 1e9))
            )
        return sp

    def write(self, run: RtRun | None, sp: Setpoint, now_ns: int) -> None:
        ctrl = self._ctrl
        if ctrl.hal.lifecycle != Lifecycle.ACTIVE:
            return
        try:
            ahead = sp.ahead[: self._ahead_max] if self._takes_ahead and sp.ahead is not None else None
            # A stop on a drive that holds the future: the drive brakes along it (JointCommand.halt),
            # and holds where it came to rest until the run is over (the host's own stop is its
            # estimate: on a curve a few degrees from the drive's brake at the bound)
            halt = self._takes_ahead and (
                sp.phase == Phase.STOPPING or (run is not None and run.executor.stopped and sp.phase == Phase.DONE)
            )
            ctrl.hal.write(
                JointCommand(
                    sp.position_rad, sp.velocity_rad_s, sp.acceleration_rad_s2, now_ns, ahead, self._period_ns, halt
                )
            )
            ctrl.last_setpoint = sp
            ctrl.hold_rad = sp.position_rad
        except LimitViolation as exc:
            ctrl.fault(f"limit: {exc}")
            if run is not None:
                run.executor.phase = Phase.DONE  # nothing more leaves the daemon; the controller holds
        except HardwareError as exc:
            ctrl.fault(f"hardware: {exc}", hardware=True)
            if run is not None:
                run.executor.phase = Phase.DONE

    def follow(self, run: RtRun, st: JointState | None, sp: Setpoint, now_ns: int) -> Setpoint:
        return sp  # the setpoint written is the reference

    def arrival(self, run: RtRun, st: JointState, now_ns: int) -> None:
        band_arrival(self._ctrl, run, st, now_ns, int(run.executor.reference_end_s * 1e9))


def band_arrival(
    ctrl: RtController, run: RtRun, st: JointState, now_ns: int, reference_end_ns: int | None = None
) -> None:
    """Arrived: the setpoints at the goal and the measured arm within the band. Not before the
    setpoints got there: the arm passing within the band while still decelerating (~19 ms early
    at 0.05 deg) is not an arrival. The instant is the hardware's sample where it has one: the
    earliest of its recent samples (JointState.earlier) that, with every one after it, is within
    the band, and not before the reference reached the goal (a tick that woke late, the host stalled
    while the drive ran its buffer, still measures the arm's arrival, not its own)."""
    band_rad = math.radians(ctrl.settings.arrival_tolerance_deg)
    goal = run.executor.goal_rad
    arrived = run.executor.reference_at_goal and bool((np.abs(st.position_rad - goal) <= band_rad).all())
    if not arrived:
        run.arrival_ns = None
    elif run.arrival_ns is None:
        if st.sampled_ns is None or reference_end_ns is None:
            run.arrival_ns = now_ns  # the tick's own time: the state is as fresh as the read
        else:
            run.arrival_ns = max(_first_in_band_ns(st, goal.tolist(), band_rad), reference_end_ns)


def _first_in_band_ns(st: JointState, goal: list[float], band_rad: float) -> int:
    first = st.sampled_ns
    for sampled_ns, q in reversed(st.earlier):
        if any(abs(a - b) > band_rad for a, b in zip(q, goal, strict=True)):
            break
        first = sampled_ns
    return first


class ProgramRuns:
    reports_end = False  # seen through the polls only: link latency more than the arm's

    def __init__(self, ctrl: RtController):
        self._ctrl = ctrl
        self._queue = ctrl.hal.trajectory_queue

    def make(self, cmd: m.Execute, now_ns: int) -> RtRun:
        ctrl = self._ctrl
        ex = ProgramExecutor(cmd.trajectory, ctrl.settings.settle_timeout_s)
        ex.start(now_ns * 1e-9)
        return RtRun(cmd.run_id, cmd.plan_id, ex, goal_counts(ctrl.profile, cmd.trajectory), now_ns)

    def lead_ticks(self, rows: int) -> int:
        """No lead: the controller starts the motion once it has it whole (the upload)."""
        return 0

    def begin(self, run: RtRun, cmd: m.Execute) -> None:
        """The whole path goes to the controller now (limits checked: a refusal is a fault)."""
        ctrl = self._ctrl
        try:
            self._queue.run(cmd.trajectory, math.radians(ctrl.settings.arrival_tolerance_deg), key=cmd.plan_id)
        except LimitViolation as exc:
            ctrl.fault(f"limit: {exc}")
            run.executor.phase = Phase.DONE
        except HardwareError as exc:
            ctrl.fault(f"hardware: {exc}", hardware=True)
            run.executor.phase = Phase.DONE

    def setpoint(self, run: RtRun, now_ns: int) -> Setpoint:
        ctrl = self._ctrl
        return ctrl.last_setpoint or Setpoint(ctrl.hold_rad, ctrl.zero, ctrl.zero, 0, Phase.SEGMENT)

    def write(self, run: RtRun | None, sp: Setpoint, now_ns: int) -> None:
        """Nothing: the controller runs the motion itself."""

    def follow(self, run: RtRun, st: JointState | None, sp: Setpoint, now_ns: int) -> Setpoint:
        """The reference the controller follows, from its report."""
        ctrl = self._ctrl
        try:
            sp = run.executor.follow(now_ns * 1e-9, st)
        except SettleTimeout as exc:
            ctrl.fault(str(exc))
            sp = run.executor.follow(now_ns * 1e-9, st)
        ctrl.last_setpoint = sp
        if st is not None and st.program is not None and st.program.started_ns is not None:
            run.start_ns = st.program.started_ns  # motion time counts from the controller's start
        return sp

    def arrival(self, run: RtRun, st: JointState, now_ns: int) -> None:
        """The controller's own arrival stamp (the band, for a state that carries no progress)."""
        if st.program is None:
            band_arrival(self._ctrl, run, st, now_ns)
            return
        if not run.executor.done or run.arrival_ns is None:
            # Kept once the motion is over: a later poll may not show it finished (the in-position
            # bit flickers while the arm comes to rest) and reports no stamp.
            run.arrival_ns = st.program.arrived_ns
        if run.queued and st.program.waited_s is not None:
            run.waited_s = st.program.waited_s
