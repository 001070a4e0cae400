"""The tick: what the real-time process does, and all it does.

Every period: apply the commands that have arrived (start a run, stop, reset, a fault from the
supervisor), take this tick's setpoint from the run's SetpointTable (or hold), write it through
the HAL (whose limit guard refuses anything outside the profile), read the state, check the
controller's faults and the following error per joint, and hand one tick sample (setpoint,
state, how late the tick woke and how long it worked) and any events to the sink. A protective
stop, a settle timeout, a run's end and its measured time are decided here, where the state is;
the supervisor only hears of them.

Faults are danger, not lateness: a following error, a controller fault (its watchdog among
them), a lost link, a limit violation. A late or skipped tick is recorded, not a fault: the
stream's controller interpolates a skipped tick, a program-mode controller runs the motion
itself, and a dead loop is caught by the controller's own watchdog and by the supervisor.

The gripper (the HAL's end effector) takes a Grip command only with the arm at rest and no
motion running; the tick watches it every tick until it completes (closed holding or empty,
open), faults, or overruns `gripper_timeout_s` (both protective stops). A held object that is
lost (holding -> empty) is reported, not a fault.

Queued steps (a program-mode controller that queues motions and gripper actions,
`Hardware.queues_steps`): an Execute or a Grip marked `queued` that comes while a step runs goes
to the controller at once, behind the steps before it, and waits here in `queued`; the
controller starts it the moment the step before it is done, with no word from the host between
them (no line latency, no upload, in the cycle). The tick follows the steps in their order: when
one ends, the next is current (its start and arrival are the controller's stamps). A fault or a
stop drops them (the controller's abort drops its queue too); a queued close that ends empty
drops them (the controller halts its queue: nothing was grasped), each reported "dropped".

The HAL's `recover` (a reset) may block for seconds on a serial link; it runs in a helper thread
while the tick keeps ticking without touching the HAL. That is the only other Python thread of
the real-time process besides the link's own readers, and it runs only in FAULT, with the arm at
rest.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from daemon.rt import messages as m
from daemon.rt.executor import Executor, Phase, ProgramExecutor, Setpoint, SettleTimeout
from hal import (
    COMPLETES,
    GripperState,
    Hardware,
    HardwareError,
    JointCommand,
    JointState,
    Lifecycle,
    LimitViolation,
)

_PHASE_INDEX = {p: i for i, p in enumerate(Phase)}


@dataclass
class RtGrip:
    request_id: int
    action: str
    start_ns: int
    deadline_ns: int
    queued: bool = False  # on the controller's queue: it starts there when the step before it is done


@dataclass
class RtRun:
    run_id: int
    plan_id: str
    executor: Executor | ProgramExecutor
    goal_counts: np.ndarray
    start_ns: int
    seq: int = 0
    arrival_ns: int | None = None
    fault: str | None = None
    stop_requested: bool = False
    done_ns: int | None = None
    queued: bool = False
    waited_s: float | None = None  # queued: how long the controller held its start for the line


class RtController:
    def __init__(self, profile, hal: Hardware, settings: m.RtSettings, sink, start_fault: str | None = None):
        self.profile = profile
        self.hal = hal
        self.settings = settings
        self.sink = sink  # .tick(record_array), .event(name, **fields)
        self.inbox: deque = deque()  # commands, appended by whoever delivers them
        self.fault_reason: str | None = start_fault
        self.run: RtRun | None = None
        self.last_state: JointState | None = None
        self.last_setpoint: Setpoint | None = None
        self.hold_rad: np.ndarray | None = None
        self.faults_seen: set[str] = set()
        self._now_ns: int | None = None
        self._zero = np.zeros(profile.dof)
        self._takes_ahead = bool(getattr(hal, "takes_ahead", False))
        self._period_ns = int(round(settings.period_s * 1e9))
        self._following_max = profile.following_error_max_rad.tolist()
        self._recovering: threading.Thread | None = None
        self._recover_result: list[bool] = []
        self._reset_request: int | None = None
        self._foreign: deque = deque()  # events reported by the HAL's own threads
        self.grip: RtGrip | None = None
        self.gripper_state: GripperState | None = None
        self.queued: deque = deque()  # RtRun | RtGrip on the controller's queue, after the current step
        self._queue_end_ns = 0  # when the last step ended (a queued grip's movement starts after it)
        self._events: deque = deque()  # this tick's events, sent after its sample
        self._hal_seen: tuple = ()
        self._faults_reported: tuple[str, ...] = ()
        self._hal_report_ns = 0
        # The tick sample as bytes of messages.tick_dtype: its header, then the vectors.
        self._header = m.TICK_HEADER
        self._sp = Setpoint(self._zero, self._zero, self._zero, 0, Phase.DONE)
        self._st = (self._zero, self._zero, np.zeros(profile.dof, dtype=np.int64), 0.0, None)
        self._sample = (-1, -1, 0, _PHASE_INDEX[Phase.DONE], 0)
        if hasattr(hal, "on_event"):
            hal.on_event = lambda event, level="warning", **fields: self._foreign.append(
                (event, {"level": level, **fields})
            )
        # The band every motion will end in, ahead of the first: set while the line is idle.
        hal.expect_arrival_tolerance(math.radians(settings.arrival_tolerance_deg))

    # --- events ---------------------------------------------------------------------------------
    def _event(self, name: str, **fields) -> None:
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
                self._event("hardware_failed", level="warning", reason=reason)
                self.hal.on_error(reason)
            return
        self.fault_reason = reason
        run = self.run
        if run is not None:
            run.fault = reason
            run.executor.stop((time.monotonic_ns() if self._now_ns is None else self._now_ns) * 1e-9)
            self._stop_program()
        elif self.queued:
            self._stop_program()
        self._drop_queued(f"in FAULT ({reason})")
        self._event("fault", reason=reason, run_id=None if run is None else run.run_id)
        if hardware and self.hal.lifecycle == Lifecycle.ACTIVE:
            self.hal.on_error(reason)

    def _stop_program(self) -> None:
        if not self.hal.streams_setpoints and self.hal.lifecycle in (Lifecycle.ACTIVE, Lifecycle.ERROR):
            try:
                self.hal.stop_trajectory()
            except HardwareError as exc:
                self._event("stop_not_sent", level="warning", error=str(exc))

    # --- commands ---------------------------------------------------------------------------------
    def _busy(self) -> bool:
        return self.run is not None or self.grip is not None or bool(self.queued)

    def _queue_refused(self) -> str | None:
        """Why a queued step cannot go behind the current ones, or None."""
        if not self.hal.queues_steps:
            return f"the {self.hal.backend} backend's controller does not queue steps"
        if self.fault_reason:
            return f"in FAULT ({self.fault_reason})"
        run = self.run
        if run is not None and (run.stop_requested or run.fault is not None):
            return f"motion {run.plan_id} is stopping"
        if self.hal.lifecycle != Lifecycle.ACTIVE:
            return f"the hardware is {self.hal.lifecycle.value}"
        return None

    def _handle(self, cmd, now_ns: int) -> None:
        if isinstance(cmd, m.Execute) and cmd.queued and self._busy():
            reason = self._queue_refused()
            if reason is None:
                reason = self._queue_run(cmd, now_ns)
            self._event("accepted", request_id=cmd.request_id, started=reason is None, reason=reason, queued=True)
        elif isinstance(cmd, m.Execute):
            reason = None
            if self.fault_reason:
                reason = f"in FAULT ({self.fault_reason})"
            elif self.run is not None:
                reason = f"motion {self.run.plan_id} is running"
            elif self._recovering is not None:
                reason = "the hardware is recovering"
            elif self.grip is not None:
                reason = f"the gripper is busy ({self.grip.action})"
            elif self.queued:
                reason = f"{len(self.queued)} step(s) are queued"
            elif self.hal.streams_setpoints and abs(cmd.table.period_s - self.settings.period_s) > 1e-12:
                reason = (
                    f"its setpoint table has a row every {cmd.table.period_s * 1000:g} ms, the loop ticks "
                    f"every {self.settings.period_s * 1000:g} ms"
                )
            if reason is None:
                self._start_run(cmd, now_ns)
            self._event("accepted", request_id=cmd.request_id, started=reason is None, reason=reason)
        elif isinstance(cmd, m.Stop):
            run = self.run
            if run is not None and not run.stop_requested and run.fault is None:
                run.stop_requested = True
                run.executor.stop(now_ns * 1e-9)
                self._stop_program()
                self._event("stopping", run_id=run.run_id)
            elif run is None and self.queued:
                self._stop_program()  # a gripper action runs: the steps after it must not
            self._drop_queued("stopped")
        elif isinstance(cmd, m.Grip):
            self._start_grip(cmd, now_ns)
        elif isinstance(cmd, m.Reset):
            self._begin_reset(cmd.request_id)
        elif isinstance(cmd, m.Fault):
            self.fault(cmd.reason, hardware=True)
        elif isinstance(cmd, m.Stage):
            if not self.hal.streams_setpoints and self.hal.lifecycle == Lifecycle.ACTIVE:
                try:
                    self.hal.stage_trajectory(cmd.plan_id, cmd.trajectory)
                except HardwareError as exc:
                    self._event("stage_refused", level="warning", plan_id=cmd.plan_id, error=str(exc))
        elif isinstance(cmd, m.Configure):
            self.settings = cmd.settings
            self.hal.expect_arrival_tolerance(math.radians(cmd.settings.arrival_tolerance_deg))

    def _start_grip(self, cmd: m.Grip, now_ns: int) -> None:
        ee = self.hal.end_effector
        reason = None
        if cmd.queued and self._busy() and ee is not None and cmd.action in COMPLETES:
            reason = self._queue_refused()
            if reason is None:
                try:
                    ee.queue(cmd.action == "close")
                except HardwareError as exc:
                    reason = f"gripper: {exc}"
            if reason is None:
                self.queued.append(RtGrip(cmd.request_id, cmd.action, now_ns, now_ns, queued=True))
            self._event(
                "grip",
                request_id=cmd.request_id,
                action=cmd.action,
                accepted=reason is None,
                reason=reason,
                queued=True,
            )
            return
        if ee is None:
            reason = f"the {self.hal.backend} backend has no gripper"
        elif cmd.action not in COMPLETES:
            reason = f"unknown gripper action {cmd.action!r} (open, close)"
        elif self.fault_reason:
            reason = f"in FAULT ({self.fault_reason})"
        elif self.run is not None:
            reason = f"motion {self.run.plan_id} is running"
        elif self.grip is not None:
            reason = f"the gripper is busy ({self.grip.action})"
        elif self.queued:
            reason = f"{len(self.queued)} step(s) are queued"
        elif self.hal.lifecycle != Lifecycle.ACTIVE:
            reason = f"the hardware is {self.hal.lifecycle.value}"
        elif not self.at_rest:
            reason = "the arm is not at rest"
        if reason is None:
            try:
                ee.open() if cmd.action == "open" else ee.close()
            except HardwareError as exc:
                self.fault(f"gripper: {exc}", hardware=True)
                reason = f"gripper: {exc}"
        if reason is None:
            timeout_ns = int(self.settings.gripper_timeout_s * 1e9)
            self.grip = RtGrip(cmd.request_id, cmd.action, now_ns, now_ns + timeout_ns)
        self._event("grip", request_id=cmd.request_id, action=cmd.action, accepted=reason is None, reason=reason)

    def _watch_gripper(self, now_ns: int) -> None:
        """Every tick while there is a gripper: its state, the running command's end or timeout."""
        ee = self.hal.end_effector
        state = ee.read()
        before = self.gripper_state
        if state is before and self.grip is None and state is not GripperState.FAULT:
            return  # the idle tick's case: nothing changed, nothing running, no fault to latch
        self.gripper_state = state
        if state != before:
            self._event("gripper", state=state.value)
        grip = self.grip
        if state == GripperState.FAULT and not self.fault_reason:
            self.fault(f"gripper: fault ({ee.fault_reason or 'reported by the gripper'})", hardware=True)
        if before == GripperState.HOLDING and state == GripperState.EMPTY and grip is None:
            self._event("gripper_lost_object", level="warning")
        if grip is None:
            return
        done = state in COMPLETES[grip.action]
        if done and grip.queued:  # the controller's own movement, not a state from before it began
            done = ee.moved_ns is not None and ee.moved_ns >= grip.start_ns and (ee.changed_ns or 0) >= ee.moved_ns
        if done or state == GripperState.FAULT or now_ns > grip.deadline_ns:
            self.grip = None
            outcome = state.value if done else "fault" if state == GripperState.FAULT else "timeout"
            # The gripper's own time where the backend stamps it (a slow link reports late), else the tick's.
            t0 = ee.moved_ns if ee.moved_ns is not None and ee.moved_ns >= grip.start_ns else grip.start_ns
            t1 = ee.changed_ns if done and ee.changed_ns is not None and ee.changed_ns >= t0 else now_ns
            if outcome == "timeout":
                self.fault(
                    f"gripper: did not {grip.action} within {self.settings.gripper_timeout_s:.2f} s "
                    f"(it is {state.value})",
                    hardware=True,
                )
            self._event(
                "grip_end",
                request_id=grip.request_id,
                action=grip.action,
                outcome=outcome,
                duration_s=(t1 - t0) * 1e-9,
                reported_after_s=(now_ns - grip.start_ns) * 1e-9,
                queued=grip.queued,
            )
            self._queue_end_ns = t1
            if grip.queued and grip.action == "close" and outcome == "empty" and self.queued:
                # The controller halted its queue: nothing was grasped, nothing after it runs.
                self._drop_queued("the close ended empty: the controller halted its queue")
                try:
                    self.hal.drop_queued()
                except HardwareError as exc:
                    self._event("drop_not_taken", level="warning", error=str(exc))
            self._promote(now_ns)

    def _start_run(self, cmd: m.Execute, now_ns: int) -> None:
        traj = cmd.trajectory
        streaming = self.hal.streams_setpoints
        if streaming:
            ex = Executor(traj, self.settings.settle_timeout_s, table=cmd.table)
        else:
            ex = ProgramExecutor(traj, self.settings.settle_timeout_s)
        ex.start(now_ns * 1e-9)
        goal_counts = np.round(traj.waypoints_rad[-1] / self.profile.rad_per_count).astype(np.int64)
        self.run = RtRun(cmd.run_id, cmd.plan_id, ex, goal_counts, now_ns)
        self._event("run_started", run_id=cmd.run_id, plan_id=cmd.plan_id, start_ns=now_ns)
        if not streaming:  # program mode: the whole path goes to the controller now (limits checked)
            try:
                self.hal.run_trajectory(traj, math.radians(self.settings.arrival_tolerance_deg), key=cmd.plan_id)
            except LimitViolation as exc:
                self.fault(f"limit: {exc}")
                ex.phase = Phase.DONE
            except HardwareError as exc:
                self.fault(f"hardware: {exc}", hardware=True)
                ex.phase = Phase.DONE

    def _queue_run(self, cmd: m.Execute, now_ns: int) -> str | None:
        """A motion behind the current steps: to the controller's queue now, current here later;
        the reason when the HAL refused it (a fault then)."""
        traj = cmd.trajectory
        ex = ProgramExecutor(traj, self.settings.settle_timeout_s)
        goal_counts = np.round(traj.waypoints_rad[-1] / self.profile.rad_per_count).astype(np.int64)
        run = RtRun(cmd.run_id, cmd.plan_id, ex, goal_counts, now_ns, queued=True)
        try:
            self.hal.run_trajectory(
                traj, math.radians(self.settings.arrival_tolerance_deg), key=cmd.plan_id, queued=True
            )
        except LimitViolation as exc:
            self.fault(f"limit: {exc}")
            return f"limit: {exc}"
        except HardwareError as exc:
            self.fault(f"hardware: {exc}", hardware=True)
            return f"hardware: {exc}"
        self.queued.append(run)
        self._event("run_queued", run_id=cmd.run_id, plan_id=cmd.plan_id, behind=len(self.queued))
        return None

    def _promote(self, now_ns: int) -> None:
        """The current step is over: the next queued one is current (the controller runs it already,
        or starts it the moment the line has it)."""
        if self.run is not None or self.grip is not None or not self.queued or self.fault_reason:
            return
        item = self.queued.popleft()
        if isinstance(item, RtGrip):
            item.start_ns = min(self._queue_end_ns or now_ns, now_ns)
            item.deadline_ns = now_ns + int(self.settings.gripper_timeout_s * 1e9)
            self.grip = item
            self._event("grip_started", request_id=item.request_id, action=item.action)
            return
        item.executor.start(now_ns * 1e-9)
        item.start_ns = now_ns
        self.run = item
        try:
            self.hal.follow_trajectory(item.plan_id)
        except HardwareError as exc:
            self.fault(f"hardware: {exc}", hardware=True)
        self._event("run_started", run_id=item.run_id, plan_id=item.plan_id, start_ns=now_ns, queued=True)

    def _drop_queued(self, reason: str) -> None:
        """The queued steps will not run (a fault, a stop, a close that ended empty): each ends
        "dropped", with the reason."""
        while self.queued:
            item = self.queued.popleft()
            if isinstance(item, RtGrip):
                self._event(
                    "grip_end",
                    request_id=item.request_id,
                    action=item.action,
                    outcome="dropped",
                    duration_s=0.0,
                    reported_after_s=0.0,
                    reason=reason,
                    queued=True,
                )
            else:
                self._event(
                    "run_end",
                    run_id=item.run_id,
                    plan_id=item.plan_id,
                    outcome="dropped",
                    measured_s=None,
                    final_error_counts=[],
                    fault=reason,
                    start_ns=None,
                    arrival_ns=None,
                    end_ns=None,
                )

    # --- reset --------------------------------------------------------------------------------------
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

    def _begin_reset(self, request_id: int) -> None:
        """Clear a FAULT: the hardware recovers first (link re-established, controller fault cleared,
        which a moving arm refuses), then a fresh state must show the arm at rest, and the arm is held
        where it really is (after a link loss, the last state is stale)."""
        if not self.fault_reason:
            self._event("reset", request_id=request_id, ok=True, reason=None)
            return
        if self.run is not None:
            self._event("reset", request_id=request_id, ok=False, reason="reset refused: the arm is not at rest")
            return
        if self._recovering is not None:
            self._event("reset", request_id=request_id, ok=False, reason="reset refused: a reset is under way")
            return
        self._reset_request = request_id
        if self.hal.lifecycle == Lifecycle.ERROR or (self.last_state is not None and self.last_state.faults):
            self._recover_result = []
            self._recovering = threading.Thread(
                target=lambda: self._recover_result.append(self.hal.recover()), name="hal-recover", daemon=True
            )
            self._recovering.start()
        else:
            self._recover_result = [True]

    def _finish_reset(self, now_ns: int) -> None:
        request, self._reset_request = self._reset_request, None
        ok = bool(self._recover_result and self._recover_result[0])
        self._recovering = None
        if not ok:
            reason = (
                "reset refused: the controller did not clear its fault "
                f"({self.hal.error_reason or 'link or controller not ready'})"
            )
            self._event("reset", request_id=request, ok=False, reason=reason)
            return
        try:
            self.last_state = self.hal.read(now_ns)
        except HardwareError as exc:
            self._event("reset", request_id=request, ok=False, reason=f"reset refused: {exc}")
            return
        if not self.at_rest:
            self._event("reset", request_id=request, ok=False, reason="reset refused: the arm is not at rest")
            return
        self.hold_rad = self.last_state.position_rad.copy()
        self.hal.guard.reset()
        self.faults_seen.clear()
        self.fault_reason = None
        self._hal_seen = ()  # the recovered HAL's state goes out before the reset's answer
        self._report_hal(now_ns)
        self._event("reset", request_id=request, ok=True, reason=None)

    # --- the tick ---------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        """One tick; never raises (the loop must survive anything): a bug is a FAULT."""
        try:
            self._tick(now_ns)
        except Exception as exc:  # noqa: BLE001 - the arm must be stopped, whatever broke
            try:
                self._event("tick_failed", level="error", error=repr(exc))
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
            self._event(event if event.startswith("link_") else f"link_{event}", **fields)
        if self._reset_request is not None:
            if self._recovering is not None and self._recovering.is_alive():
                self._fill(now_ns, None, None)
                return  # the HAL is the helper's until it is back
            self._finish_reset(now_ns)
        run = self.run
        if self.hold_rad is None:  # first tick: learn where the arm is, hold it there
            try:
                st = self.hal.read(now_ns)
            except HardwareError as exc:
                self.fault(f"hardware: {exc}", hardware=True)
                self._fill(now_ns, None, None)
                return
            self.last_state = st
            self.hold_rad = st.position_rad.copy()
        streaming = self.hal.streams_setpoints
        if run is not None and not streaming:
            sp = self.last_setpoint or Setpoint(self.hold_rad, self._zero, self._zero, 0, Phase.SEGMENT)
        elif run is not None:
            try:
                sp = run.executor.step(now_ns * 1e-9, self.last_state.in_position if self.last_state else False)
            except SettleTimeout as exc:
                self.fault(str(exc))
                sp = run.executor.step(now_ns * 1e-9, False)
        else:
            sp = Setpoint(self.hold_rad, self._zero, self._zero, 0, Phase.DONE)
        if self.hal.lifecycle == Lifecycle.ACTIVE and streaming:
            try:
                ahead = sp.ahead if self._takes_ahead else None
                self.hal.write(
                    JointCommand(
                        sp.position_rad, sp.velocity_rad_s, sp.acceleration_rad_s2, now_ns, ahead, self._period_ns
                    )
                )
                self.last_setpoint = sp
                self.hold_rad = sp.position_rad
            except LimitViolation as exc:
                self.fault(f"limit: {exc}")
                if run is not None:
                    run.executor.phase = Phase.DONE  # nothing more leaves the daemon; the controller holds
            except HardwareError as exc:
                self.fault(f"hardware: {exc}", hardware=True)
                if run is not None:
                    run.executor.phase = Phase.DONE
        try:
            st = self.hal.read(now_ns)
        except HardwareError as exc:
            self.fault(f"hardware: {exc}", hardware=True)
            st = None
        if run is not None and not streaming:  # the reference the controller follows, from its report
            try:
                sp = run.executor.follow(now_ns * 1e-9, st)
            except SettleTimeout as exc:
                self.fault(str(exc))
                sp = run.executor.follow(now_ns * 1e-9, st)
            self.last_setpoint = sp
            if st is not None and st.program is not None and st.program.started_ns is not None:
                run.start_ns = st.program.started_ns  # motion time counts from the controller's start
        if st is not None:
            self.last_state = st
            if st.faults != self._faults_reported:
                self._faults_reported = st.faults
                self._event("controller_faults", faults=list(st.faults))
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
        if self.hal.end_effector is not None and st is not None:
            self._watch_gripper(now_ns)
        self._fill(now_ns, sp, st)
        if run is not None:
            run.seq += 1
            if st is not None and st.program is not None:  # the controller's own arrival stamp
                if not run.executor.done or run.arrival_ns is None:
                    # Kept once the motion is over: a later poll may not show it finished (the
                    # in-position bit flickers while the arm comes to rest) and reports no stamp.
                    run.arrival_ns = st.program.arrived_ns
                if run.queued and st.program.waited_s is not None:
                    run.waited_s = st.program.waited_s
            elif st is not None:
                # Not before the setpoints got there: the arm passing within the band while still
                # decelerating (~19 ms early at 0.05 deg) is not an arrival.
                band_rad = math.radians(self.settings.arrival_tolerance_deg)
                arrived = run.executor.reference_at_goal and bool(
                    (np.abs(st.position_rad - run.executor.goal_rad) <= band_rad).all()
                )
                run.arrival_ns = (run.arrival_ns or now_ns) if arrived else None
            if run.executor.done:
                run.done_ns = run.done_ns or now_ns
                waited = (now_ns - run.done_ns) * 1e-9
                # With a step queued behind it the arm goes on at once: the controller's in-position
                # ended the motion (its arrival stamp is in), there is no rest to wait for.
                if st is None or self.at_rest or waited > self.settings.rest_timeout_s or self.queued:
                    if not (st is None or self.at_rest or self.queued):
                        self._event("not_at_rest", level="warning", waited_s=round(waited, 3))
                    self._finish_run(run, st)
        self._report_hal(now_ns)

    def _finish_run(self, run: RtRun, st: JointState | None) -> None:
        # Chained, the arm may be on its next motion already: its end error is not this state's
        # (its arrival within the band is the controller's own stamp).
        went_on = bool(self.queued) and st is not None and st.moving
        err = [] if st is None or went_on else [int(v) for v in np.abs(run.goal_counts - st.counts)]
        outcome = "fault" if run.fault is not None else "stopped" if run.stop_requested else "done"
        measured = None
        if outcome == "done" and run.arrival_ns is not None:
            measured = (run.arrival_ns - run.start_ns) * 1e-9
        self.run = None
        if st is not None:
            self.hold_rad = st.position_rad.copy() if outcome != "done" else run.executor.goal_rad.copy()
        # The link's counters as they are at the run's end, ahead of it: a status asked for once the
        # run is over shows what it did (an upload within the last second did not show before).
        self._report_hal(self._now_ns or time.monotonic_ns(), force=True)
        self._event(
            "run_end",
            run_id=run.run_id,
            plan_id=run.plan_id,
            outcome=outcome,
            measured_s=measured,
            final_error_counts=err,
            fault=run.fault,
            start_ns=run.start_ns,
            arrival_ns=run.arrival_ns,
            # the stop until at rest, as the tick saw it every period (program mode: seen through the
            # polls only, so it is link latency more than the arm's; not reported)
            end_ns=self._now_ns if self.hal.streams_setpoints else None,
            waited_s=run.waited_s,
            queued=run.queued,
        )
        self._queue_end_ns = run.arrival_ns or self._now_ns or 0
        if outcome != "done":
            self._drop_queued(f"motion {run.plan_id} ended {outcome}")
        self._promote(self._now_ns or time.monotonic_ns())

    def _report_hal(self, now_ns: int, force: bool = False) -> None:
        """The HAL's lifecycle when it changes, its link counters once a second (and when forced)."""
        hal = self.hal
        seen = (hal.lifecycle.value, hal.error_reason)
        if force or seen != self._hal_seen or now_ns - self._hal_report_ns > 1_000_000_000:
            self._hal_seen, self._hal_report_ns = seen, now_ns
            self._event(
                "hal",
                backend=hal.backend,
                lifecycle=seen[0],
                error=seen[1],
                streams=hal.streams_setpoints,
                queues=hal.queues_steps,
                link=hal.stats() if hasattr(hal, "stats") else None,
            )

    def _fill(self, now_ns: int, sp: Setpoint | None, st: JointState | None) -> None:
        """Keep this tick's sample (the loop adds its timing and sends it, in after_tick)."""
        run = self.run
        if sp is not None:
            self._sp = sp
        if st is not None:
            flags = m.HAS_STATE | (m.IN_POSITION if st.in_position else 0) | (m.MOVING if st.moving else 0)
            ref = st.reference_rad
            if ref is not None:
                flags |= m.HAS_REFERENCE
            if self.at_rest:
                flags |= m.AT_REST
            self._st = (st.position_rad, st.velocity_rad_s, st.counts, st.hardware_time_s, ref)
        else:
            flags = 0
        segment, phase = (
            (self._sp.segment, _PHASE_INDEX[self._sp.phase])
            if run is None
            else (run.executor.segment, _PHASE_INDEX[run.executor.phase])
        )
        self._sample = (-1 if run is None else run.run_id, -1 if run is None else run.seq, segment, phase, flags)

    def after_tick(self, deadline_ns: int, wake_ns: int, end_ns: int, ticks: int, missed: int, overruns: int) -> None:
        """Called by the loop after each tick: the sample, packed with the tick's timing (one struct
        and one concatenation: the record's layout is messages.tick_dtype), then the tick's events."""
        sp, (q, v, counts, hw_time_s, ref) = self._sp, self._st
        hold = self.hold_rad if self.hold_rad is not None else self._zero
        header = self._header.pack(
            deadline_ns,
            wake_ns,
            end_ns - wake_ns,
            ticks,
            missed,
            overruns,
            getattr(self.sink, "dropped", 0),
            *self._sample,
            hw_time_s,
        )
        vectors = np.concatenate(
            (sp.position_rad, sp.velocity_rad_s, sp.acceleration_rad_s2, hold, q, v, self._zero if ref is None else ref)
        )
        self.sink.tick(header + vectors.tobytes() + counts.astype(np.int64, copy=False).tobytes())
        self.flush_events()
