"""The supervisor's side of the real-time hand-off: it follows the tick's samples and events
(the arm's mirrored state, the records, the state machine's transitions) and handles the faults
seen on either side (a fault the tick reports, a real-time process that died or stalled).

A mixin of Supervisor: these methods run on the real-time link's pump thread (or, inline, on the
loop thread of the tests' rig) and take the supervisor's lock for what they change.
"""

from __future__ import annotations

from dataclasses import replace

from daemon.rt import messages as m
from daemon.rt.executor import Phase, Setpoint
from daemon.rt.stats import LoopFigures
from daemon.runtime import pause
from daemon.runtime.runs import close_in_background, result_of
from daemon.runtime.state import RequestError, State
from hal import JointState

_PHASES = list(Phase)


class RtFollower:
    def on_rt_tick(self, rec) -> None:
        r = rec[0]
        flags = int(r["flags"])
        st = None
        if flags & m.HAS_STATE:
            st = JointState(
                int(r["deadline_ns"]),
                float(r["hw_time_s"]),
                r["q"].copy(),
                r["v"].copy(),
                r["counts"].copy(),
                bool(flags & m.IN_POSITION),
                bool(flags & m.MOVING),
                self.last_state.faults if self.last_state is not None else (),
                r["ref_q"].copy() if flags & m.HAS_REFERENCE else None,
            )
        phase = _PHASES[int(r["phase"])]
        sp = Setpoint(r["sp_q"].copy(), r["sp_v"].copy(), r["sp_a"].copy(), int(r["segment"]), phase)
        with self._lock:
            if st is not None:
                self.last_state = st
            self.last_setpoint = sp
            self.hold_rad = r["hold_q"].copy()
            self._at_rest = bool(flags & m.AT_REST)
            self.tick_stats.add(int(r["wake_ns"] - r["deadline_ns"]), int(r["work_ns"]))
            self.tick_stats.counters = (int(r["ticks"]), int(r["missed"]), int(r["overruns"]), int(r["dropped"]))
            run = self.run
            if run is not None and int(r["run"]) == run.run_id:
                run.segment, run.phase = int(r["segment"]), phase
                if run.recorder is not None:
                    t_ns, seq = int(r["deadline_ns"]), int(r["seq"])
                    run.recorder.setpoint(
                        t_ns,
                        seq,
                        sp,
                        lateness_us=(int(r["wake_ns"]) - t_ns) / 1000.0,
                        work_us=int(r["work_ns"]) / 1000.0,
                        missed=int(r["missed"]),
                    )
                    if st is not None:
                        run.recorder.state(t_ns, seq, st)
        if self.observer is not None:
            self.observer.sample(int(r["deadline_ns"]), int(r["seq"]), sp, st)
        if self.on_tick is not None:
            self.on_tick(int(r["wake_ns"]))

    def on_rt_event(self, ev: m.Event) -> None:
        f = ev.fields
        with self._lock:
            if ev.name in ("accepted", "reset", "grip"):
                self.requests.answer(f["request_id"], f)
                if ev.name == "reset" and f["ok"] and self.state == State.FAULT:
                    self.fault_reason = None
                    self._set_state(State.IDLE, reset=True)
                return
            if ev.name == "run_started":
                if self.run is None and self.queued_runs and self.queued_runs[0].run_id == f["run_id"]:
                    self.run = self.queued_runs.popleft()  # the controller went on to it
                run = self.run
                if run is not None and run.run_id == f["run_id"]:
                    run.start_ns = f["start_ns"]
                    self._set_state(
                        State.MOVING,
                        plan_id=run.plan.plan_id,
                        computed_s=round(run.plan.plan.trajectory.motion_time_s, 4),
                    )
                return
            if ev.name == "stopping":
                if self.run is not None:
                    self.run.stop_requested = True
                    self.record_event("stop", t_ns=ev.t_ns, plan_id=self.run.plan.plan_id, at_ns=f.get("at_ns"))
                    pause.on_stopping(self, self.run, f, ev.t_ns)
                if self.state == State.MOVING:
                    self._set_state(State.STOPPING)
                return
            if ev.name == "fault":
                self._fault(f["reason"], ev.t_ns)
                return
            self._follow_line(ev.name, f)
            if ev.name == "grip_end":
                self.grip_endings.end(f["request_id"], f)
            elif ev.name == "gripper":
                self.gripper_state = f["state"]
            if ev.name == "run_end":
                self._finish_run(f)
                return
            if ev.name == "hal":
                self.hal_status = {
                    "backend": f["backend"],
                    "lifecycle": f["lifecycle"],
                    "error": f["error"],
                    "link": f.get("link"),
                    "streams": f.get("streams", True),
                    "queues": f.get("queues", False),
                    "holds_future": f.get("holds_future", False),
                }
                return
            if ev.name == "controller_faults":
                if self.last_state is not None:
                    self.last_state = replace(self.last_state, faults=tuple(f["faults"]))
                return
            if ev.name == "ready":
                self.rt_info = dict(f)
            fields = {k: v for k, v in f.items() if k != "level"}
            self.record_event(ev.name, level=f.get("level", "info"), t_ns=ev.t_ns, **fields)

    def _follow_line(self, name: str, f: dict) -> None:
        """Where the run's line started (a hand-over's row counts from it), and the run's plan
        once a hand-over took place (recorded as events too)."""
        run = self.run
        if run is None or f.get("run_id") != run.run_id:
            return
        if name == "line_started":
            run.line_start_ns = f["start_ns"]
        elif name == "handed_over":
            run.plan, run.handing_over = run.handing_over or run.plan, None

    def _fault(self, reason: str, t_ns: int | None = None) -> None:
        if self.state == State.FAULT and self.fault_reason:
            return
        self.fault_reason = reason
        if self.run is not None:
            self.run.fault = reason
        self.record_event("fault", level="error", t_ns=t_ns, reason=reason)
        pause.end_paused(self, "fault", reason)
        self._set_state(State.FAULT, reason=reason)

    def fault(self, reason: str) -> None:
        """A fault seen on this side (the real-time process died or stalled): FAULT with the reason,
        and the tick told to stop the arm, if it still can."""
        with self._lock:
            self._fault(reason)
        try:
            self._send(m.Fault(reason))
        except RequestError:
            pass  # no tick to tell: the controller's own watchdog stops the arm

    def rt_lost(self, reason: str) -> None:
        """The real-time process is gone: whatever run it had ends in FAULT, its record is finished."""
        self.fault(reason)
        with self._lock:
            for run in [r for r in (self.run, *self.queued_runs) if r is not None]:
                self._finish_run(
                    {
                        "run_id": run.run_id,
                        "outcome": "fault" if run is self.run else "dropped",
                        "measured_s": None,
                        "final_error_counts": [],
                        "fault": run.fault or reason,
                    }
                )
            self.hal_status = dict(self.hal_status, lifecycle="error", error=reason)

    def _finish_run(self, f: dict) -> None:
        queued = self._queued_run(f["run_id"])  # dropped before it was current (a fault, a stop, a missed grasp)
        run = self.run if queued is None else queued
        if run is None or run.run_id != f["run_id"]:
            return
        result = result_of(run, f)
        if queued is not None:
            self.queued_runs.remove(run)
        else:
            self.run = None
        paused = queued is None and pause.on_run_end(self, run, f)
        if not paused:
            self.record_event(
                "motion_end", record_of=run, **{k: v for k, v in result.to_dict().items() if k != "record"}
            )
        if self.state in (State.MOVING, State.STOPPING) and self.run is None and not self.queued_runs:
            self._set_state(State.IDLE)
        if not paused:
            self.publish_result(result)
        if run.recorder is not None:
            t = close_in_background(run.recorder, self.on_record_closed)
            self._closing = [c for c in self._closing if c.is_alive()] + [t]

    def publish_result(self, result) -> None:
        """A motion's result, for its waiters. Published last: whoever sees it (a waiter, a reader
        without the lock) sees the state it left behind, never MOVING with no run."""
        self.results.append(result)
        self.last_result = result
        self._run_ended.notify_all()

    def loop_figures(self) -> LoopFigures:
        with self._lock:
            return self.tick_stats.figures()
