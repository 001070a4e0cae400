"""The tick: what the real-time process does, and all it does.

Every period: apply the commands that have arrived (start a run, stop, reset, a fault from the
supervisor), take this tick's setpoint and hand it to the hardware, read the state, check the
controller's faults and the following error per joint, and hand one tick sample (setpoint,
state, how late the tick woke and how long it worked) and any events to the sink. A protective
stop, a settle timeout, a run's end and its measured time are decided here, where the state is;
the supervisor only hears of them.

The controller is the manager; the work is done by small strategies chosen from the hardware's
parts (hal/parts.py):
- how a motion runs: `runs.StreamingRuns` (a setpoint sink) or `runs.ProgramRuns` (a trajectory
  queue);
- the steps queued behind the current one on a controller that queues them: `steps.StepQueue`;
- the gripper, when the hardware has an end effector: `gripper_watch.GripperWatch`;
- whether a command may start: `refusal.refusal`, a code (outcomes.Refusal) and a reason;
- the sample: `sample.TickSample`.

Faults are danger, not lateness: a following error, a controller fault (its watchdog among
them), a lost link, a limit violation. A late or skipped tick is recorded, not a fault: the
stream's controller interpolates a skipped tick, a program-mode controller runs the motion
itself, and a dead loop is caught by the controller's own watchdog and by the supervisor.

A reset (`reset.Reset`) clears a FAULT once the hardware has recovered and the arm is at rest.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from daemon.rt import messages as m
from daemon.rt.executor import Phase, Setpoint
from daemon.rt.gripper_watch import GripperWatch
from daemon.rt.outcomes import RunOutcome, answer_fields
from daemon.rt.refusal import refusal
from daemon.rt.reset import Reset
from daemon.rt.runs import ProgramRuns, StreamingRuns
from daemon.rt.sample import TickSample
from daemon.rt.steps import RtGrip, RtRun, StepQueue, goal_counts
from hal import Hardware, HardwareError, JointState, Lifecycle


class RtController:
    def __init__(self, profile, hal: Hardware, settings: m.RtSettings, sink, start_fault: str | None = None):
        self.profile = profile
        self.hal = hal
        self.settings = settings
        self.sink = sink  # .tick(record_bytes), .event(name, **fields)
        self.inbox: deque = deque()  # commands, appended by whoever delivers them
        self.fault_reason: str | None = start_fault
        self.run: RtRun | None = None
        self.grip: RtGrip | None = None
        self.last_state: JointState | None = None
        self.last_setpoint: Setpoint | None = None
        self.hold_rad: np.ndarray | None = None
        self.faults_seen: set[str] = set()
        self.zero = np.zeros(profile.dof)
        self.runs = StreamingRuns(self) if hal.trajectory_queue is None else ProgramRuns(self)
        self.steps = StepQueue(self)
        self.gripper = GripperWatch(self)
        self.sample = TickSample(profile.dof)
        self._now_ns: int | None = None
        self._following_max = profile.following_error_max_rad.tolist()
        self.reset = Reset(self)
        self._foreign: deque = deque()  # events reported by the HAL's own threads
        self._events: deque = deque()  # this tick's events, sent after its sample
        self.hal_seen: tuple = ()
        self._faults_reported: tuple[str, ...] = ()
        self._hal_report_ns = 0
        hal.on_event = lambda event, level="warning", **fields: self._foreign.append(
            (event, {"level": level, **fields})
        )
        # The band every motion will end in, ahead of the first: set while the line is idle.
        hal.expect_arrival_tolerance(math.radians(settings.arrival_tolerance_deg))

    @property
    def recovering(self) -> bool:
        return self.reset.recovering

    @property
    def busy(self) -> bool:
        return self.run is not None or self.grip is not None or bool(self.steps)

    # --- events ---------------------------------------------------------------------------------
    def event(self, name: str, **fields) -> None:
        """Events go out after the tick's sample (after_tick): the supervisor sees the tick a run
        ended in before the run's end."""
        self._events.append((name, fields))

    def flush_events(self) -> None:
        events = self._events
        while events:
            name, fields = events.popleft()
            self.sink.event(name, **fields)

    def fault(self, reason: str, hardware: bool = False) -> None:
        """Protective stop: decelerate along the line, latch FAULT with the reason. A hardware
        failure while latched (the first fault was not the hardware's, or a recovery's set-up
        failed after it) still leaves the HAL in ERROR: the reset then recovers it, where a HAL
        left ACTIVE and failing every read would refuse every reset."""
        if self.fault_reason:
            if hardware and self.hal.lifecycle == Lifecycle.ACTIVE:
                self.event("hardware_failed", level="warning", reason=reason)
                self.hal.on_error(reason)
            return
        self.fault_reason = reason
        run = self.run
        if run is not None:
            run.fault = reason
            run.executor.stop((time.monotonic_ns() if self._now_ns is None else self._now_ns) * 1e-9)
            self._stop_program()
        elif self.steps:
            self._stop_program()
        self.steps.drop(f"in FAULT ({reason})")
        self.event("fault", reason=reason, run_id=None if run is None else run.run_id)
        if hardware and self.hal.lifecycle == Lifecycle.ACTIVE:
            self.hal.on_error(reason)

    def _stop_program(self) -> None:
        queue = self.hal.trajectory_queue
        if queue is not None and self.hal.lifecycle in (Lifecycle.ACTIVE, Lifecycle.ERROR):
            try:
                queue.stop()
            except HardwareError as exc:
                self.event("stop_not_sent", level="warning", error=str(exc))

    # --- commands ---------------------------------------------------------------------------------
    def _handle(self, cmd, now_ns: int) -> None:
        if isinstance(cmd, m.Execute):
            self._execute(cmd, now_ns)
        elif isinstance(cmd, m.Stop):
            self._stop(now_ns)
        elif isinstance(cmd, m.HandOver):
            self._hand_over(cmd, now_ns)
        elif isinstance(cmd, m.Grip):
            self.gripper.start(cmd, now_ns)
        elif isinstance(cmd, m.Reset):
            self.reset.begin(cmd.request_id)
        elif isinstance(cmd, m.Fault):
            self.fault(cmd.reason, hardware=True)
        elif isinstance(cmd, m.Stage):
            queue = self.hal.trajectory_queue
            if queue is not None and self.hal.lifecycle == Lifecycle.ACTIVE:
                try:
                    queue.stage(cmd.plan_id, cmd.trajectory)
                except HardwareError as exc:
                    self.event("stage_refused", level="warning", plan_id=cmd.plan_id, error=str(exc))
        elif isinstance(cmd, m.Configure):
            self.settings = cmd.settings
            self.hal.expect_arrival_tolerance(math.radians(cmd.settings.arrival_tolerance_deg))

    def _execute(self, cmd: m.Execute, now_ns: int) -> None:
        queued = cmd.queued and self.busy
        if queued:
            refused = refusal(self, queued=True) or self.steps.queue_run(cmd, now_ns)
        else:
            refused = refusal(self, table_period_s=cmd.table.period_s if cmd.table is not None else None)
            if refused is None:
                run = self.runs.make(cmd, now_ns)
                self.run = run
                self.event("run_started", run_id=cmd.run_id, plan_id=cmd.plan_id, start_ns=run.start_ns)
                self.runs.begin(run, cmd)
        self.event(
            "accepted",
            request_id=cmd.request_id,
            started=refused is None,
            **answer_fields(refused),
            **({"queued": True} if queued else {}),
        )

    def _hand_over(self, cmd: m.HandOver, now_ns: int) -> None:
        run = self.run
        if run is None or run.run_id != cmd.run_id or run.fault is not None:
            reason = f"motion run {cmd.run_id} is over"
        else:
            reason = run.executor.hand_over(cmd.segment, cmd.row, cmd.trajectory, cmd.table, now_ns * 1e-9)
            if reason is None:
                run.goal_counts = goal_counts(self.profile, cmd.trajectory)  # a new goal's, where it has one
        self.event("accepted", request_id=cmd.request_id, started=reason is None, reason=reason, code=None)

    def _stop(self, now_ns: int) -> None:
        run = self.run
        if run is not None and not run.stop_requested and run.fault is None:
            run.stop_requested = True
            run.executor.stop(now_ns * 1e-9)
            self._stop_program()
            ex = run.executor
            # where on its path the stop began (its table's row): the supervisor's pause resumes there
            self.event("stopping", run_id=run.run_id, at_ns=now_ns, segment=ex.segment, row=ex.stop_row)
        elif run is None and self.steps:
            self._stop_program()  # a gripper action runs: the steps after it must not
        self.steps.drop("stopped")

    @property
    def at_rest(self) -> bool:
        st = self.last_state
        moving = self.run is not None and not self.run.executor.done
        # The controller's own judgement first; the measured velocity dithers by about a count per
        # filter time at rest, so its threshold sits above that.
        if st is None or moving or st.moving:
            return False
        limit = self.settings.at_rest_rad_s  # five floats, every idle tick: plain Python, no numpy call
        return all(-limit < v < limit for v in st.velocity_rad_s.tolist())

    # --- the tick ---------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        """One tick; never raises (the loop must survive anything): a bug is a FAULT."""
        try:
            self._tick(now_ns)
        except Exception as exc:  # noqa: BLE001 - the arm must be stopped, whatever broke
            try:
                self.event("tick_failed", level="error", error=repr(exc))
                self.fault(f"internal: {type(exc).__name__}: {exc}", hardware=True)
            except Exception:  # noqa: BLE001
                pass

    def _tick(self, now_ns: int) -> None:
        self._now_ns = now_ns
        inbox = self.inbox
        while inbox:
            self._handle(inbox.popleft(), now_ns)
        while self._foreign:
            event, fields = self._foreign.popleft()
            self.event(event if event.startswith("link_") else f"link_{event}", **fields)
        if self.reset.pending:
            if self.reset.hardware_busy:
                self.sample.fill(self.run, None, None, False)
                return  # the HAL is the helper's until it is back
            self.reset.finish(now_ns)
        if self.hold_rad is None and not self._learn_position(now_ns):
            return
        run, runs = self.run, self.runs
        if run is not None:
            sp = runs.setpoint(run, now_ns)
        else:
            sp = Setpoint(self.hold_rad, self.zero, self.zero, 0, Phase.DONE)
        runs.write(run, sp, now_ns)
        try:
            st = self.hal.read(now_ns)
        except HardwareError as exc:
            self.fault(f"hardware: {exc}", hardware=True)
            st = None
        if run is not None:
            sp = runs.follow(run, st, sp, now_ns)
        if st is not None:
            self._check(run, st, sp)
            if self.hal.end_effector is not None:
                self.gripper.watch(now_ns)
        self.sample.fill(self.run, sp, st, st is not None and self.at_rest)
        if run is not None:
            run.seq += 1
            if st is not None:
                runs.arrival(run, st, now_ns)
            if run.executor.done:
                self._maybe_finish(run, st, now_ns)
        self.report_hal(now_ns)

    def _learn_position(self, now_ns: int) -> bool:
        """The first tick: where the arm is, held there."""
        try:
            st = self.hal.read(now_ns)
        except HardwareError as exc:
            self.fault(f"hardware: {exc}", hardware=True)
            self.sample.fill(self.run, None, None, False)
            return False
        self.last_state = st
        self.hold_rad = st.position_rad.copy()
        return True

    def _check(self, run: RtRun | None, st: JointState, sp: Setpoint) -> None:
        """The state: a new controller fault, or a following error, is a protective stop."""
        self.last_state = st
        if st.faults != self._faults_reported:
            self._faults_reported = st.faults
            self.event("controller_faults", faults=list(st.faults))
        fresh = set(st.faults) - self.faults_seen if st.faults else None
        if fresh:
            self.faults_seen |= fresh
            self.fault(f"controller: {', '.join(sorted(fresh))}")
        if run is not None and run.fault is None and not run.stop_requested:
            ref = (sp.position_rad if st.reference_rad is None else st.reference_rad).tolist()
            q, limit = st.position_rad.tolist(), self._following_max
            for i in range(len(q)):  # five floats: plain Python beats numpy's per-call overhead
                err = abs(ref[i] - q[i])
                if not err <= limit[i]:
                    self.fault(
                        f"following error: joint {i + 1} is {math.degrees(err):.2f} deg from its setpoint "
                        f"(limit {math.degrees(limit[i]):.1f} deg)"
                    )
                    break

    def _maybe_finish(self, run: RtRun, st: JointState | None, now_ns: int) -> None:
        """The setpoints are done: the run ends once the arm is at rest (or the rest wait is over).
        With a step queued behind it the arm goes on at once: the controller's in-position ended
        the motion (its arrival stamp is in), there is no rest to wait for."""
        run.done_ns = run.done_ns or now_ns
        waited = (now_ns - run.done_ns) * 1e-9
        if st is None or self.at_rest or waited > self.settings.rest_timeout_s or self.steps:
            if not (st is None or self.at_rest or self.steps):
                self.event("not_at_rest", level="warning", waited_s=round(waited, 3))
            self._finish_run(run, st)

    def _finish_run(self, run: RtRun, st: JointState | None) -> None:
        # Chained, the arm may be on its next motion already: its end error is not this state's
        # (its arrival within the band is the controller's own stamp).
        went_on = bool(self.steps) and st is not None and st.moving
        err = [] if st is None or went_on else [int(v) for v in np.abs(run.goal_counts - st.counts)]
        if run.fault is not None:
            outcome = RunOutcome.FAULT
        else:
            outcome = RunOutcome.STOPPED if run.stop_requested else RunOutcome.DONE
        measured = None
        if outcome is RunOutcome.DONE and run.arrival_ns is not None:
            measured = (run.arrival_ns - run.start_ns) * 1e-9
        self.run = None
        if st is not None:
            self.hold_rad = st.position_rad.copy() if outcome is not RunOutcome.DONE else run.executor.goal_rad.copy()
        now_ns = self._now_ns or time.monotonic_ns()
        # The link's counters as they are at the run's end, ahead of it: a status asked for once the
        # run is over shows what it did.
        self.report_hal(now_ns, force=True)
        self.event(
            "run_end",
            run_id=run.run_id,
            plan_id=run.plan_id,
            outcome=outcome,
            measured_s=measured,
            final_error_counts=err,
            fault=run.fault,
            start_ns=run.start_ns,
            arrival_ns=run.arrival_ns,
            # the stop until at rest, as the tick saw it every period (not reported where the
            # tick sees the arm only through the polls)
            end_ns=self._now_ns if self.runs.reports_end else None,
            waited_s=run.waited_s,
            queued=run.queued,
        )
        self.steps.end_ns = run.arrival_ns or self._now_ns or 0
        if outcome is not RunOutcome.DONE:
            self.steps.drop(f"motion {run.plan_id} ended {outcome}")
        self.steps.promote(now_ns)

    def report_hal(self, now_ns: int, force: bool = False) -> None:
        """The HAL's lifecycle when it changes, its link counters once a second (and when forced)."""
        hal = self.hal
        seen = (hal.lifecycle.value, hal.error_reason)
        if force or seen != self.hal_seen or now_ns - self._hal_report_ns > 1_000_000_000:
            self.hal_seen, self._hal_report_ns = seen, now_ns
            self.event(
                "hal",
                backend=hal.backend,
                lifecycle=seen[0],
                error=seen[1],
                streams=hal.setpoint_sink is not None,
                # the drive holds the future: a stop is its brake along the rows (RowBuffer.halt)
                holds_future=hal.setpoint_sink is not None and hal.setpoint_sink.takes_ahead,
                queues=hal.trajectory_queue is not None,
                link=hal.stats(),
            )

    def after_tick(self, deadline_ns: int, wake_ns: int, end_ns: int, ticks: int, missed: int, overruns: int) -> None:
        """Called by the loop after each tick: the sample, packed with the tick's timing (the
        record's layout is messages.tick_dtype), then the tick's events."""
        dropped = getattr(self.sink, "dropped", 0)
        self.sink.tick(self.sample.pack(deadline_ns, wake_ns, end_ns, ticks, missed, overruns, dropped, self.hold_rad))
        self.flush_events()
