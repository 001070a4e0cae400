"""The supervisor: pickd's state machine, on the far side of the real-time hand-off.

States: IDLE, PLANNING (a plan is being computed while idle), MOVING, STOPPING, FAULT.

    IDLE --plan--> PLANNING --done--> IDLE --execute--> MOVING --at goal, settled--> IDLE
    MOVING --stop--> STOPPING --at rest--> IDLE
    any --fault--> FAULT (the arm decelerates along its line) --reset, at rest--> IDLE

The tick itself (setpoint table -> HAL -> state -> checks, protective stops, the run's end) runs
in the real-time process (daemon.rt.controller); the supervisor sends it commands and follows its
tick samples and events (daemon.rt.link): it mirrors the arm's state for `status`, writes the
MCAP records, keeps the plans and the results, and answers the control API. Nothing here can
delay a tick: the only way to the tick is a pipe the tick reads without waiting.

Planning runs in the worker process; the setpoint table of a plan (every tick of its motion) is
computed here, when the plan is made.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from concurrent.futures import Future
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from daemon.core.errors import PickdError
from daemon.core.pick import JointTarget, PickPlan, Target
from daemon.core.scene import Scene
from daemon.rt import messages as m
from daemon.rt.executor import Phase, Setpoint
from daemon.rt.link import RtGone
from daemon.rt.stats import LoopFigures, TickStats
from daemon.rt.table import SetpointTable, build_table
from daemon.runtime.record import RunRecorder
from hal import JointState

_PHASES = list(Phase)


class State(StrEnum):
    IDLE = "IDLE"
    PLANNING = "PLANNING"
    MOVING = "MOVING"
    STOPPING = "STOPPING"
    FAULT = "FAULT"


class RequestError(PickdError):
    """A request the supervisor refuses now (busy, fault, stale plan); `code` for the API."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class StoredPlan:
    plan_id: str
    plan: PickPlan
    scene_key: tuple[str, int]
    label: str
    table: SetpointTable  # every tick of the motion, at the loop's period


@dataclass
class MotionRun:
    """The supervisor's side of a run: what it records, and where the tick says it is."""

    plan: StoredPlan
    run_id: int
    recorder: RunRecorder | None
    start_ns: int
    segment: int = 0
    phase: Phase = Phase.SEGMENT
    stop_requested: bool = False
    fault: str | None = None

    @property
    def goal_rad(self) -> np.ndarray:
        return self.plan.plan.trajectory.waypoints_rad[-1]


@dataclass(frozen=True)
class MotionResult:
    plan_id: str
    label: str
    computed_s: float
    measured_s: float | None  # start to arrival (None when stopped or faulted before arriving)
    final_error_counts: list[int]
    outcome: str  # "done", "stopped", "fault"
    fault: str | None
    record: str | None
    segments: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class MotionSettings:
    arrival_tolerance_deg: float = 0.05
    settle_timeout_s: float = 2.0
    start_tolerance_deg: float = 0.05
    record_dir: Path | None = None
    at_rest_rad_s: float = 0.01
    rest_timeout_s: float = 5.0  # a run whose arm does not come to rest ends anyway (logged)
    rate_hz: float = 250.0  # the loop's: the setpoint tables' period
    overrun_warning: int = 5  # consecutive overruns that are logged

    def realtime(self) -> m.RtSettings:
        return m.RtSettings(
            1.0 / self.rate_hz,
            self.arrival_tolerance_deg,
            self.settle_timeout_s,
            self.at_rest_rad_s,
            self.rest_timeout_s,
            self.overrun_warning,
        )


def _deg(q) -> list[float]:
    return [round(math.degrees(float(v)), 4) for v in q]


class Supervisor:
    def __init__(
        self,
        profile,
        scene: Scene,
        worker,
        settings: MotionSettings = MotionSettings(),
        log=None,
        scene_dict: dict | None = None,
        start_in_fault: str | None = None,
    ):
        self.profile = profile
        self.worker = worker
        self.settings = settings
        self.log = log
        self.rt = None  # daemon.rt.link.InlineRt or ProcessRt: set before the first tick
        self._lock = threading.RLock()
        self.state = State.IDLE
        self.fault_reason: str | None = None
        self.scene = scene
        self._scene_dict = scene_dict if scene_dict is not None else scene.to_dict()
        self.scene_version = 1
        self.plans: OrderedDict[str, StoredPlan] = OrderedDict()
        self._next_plan = 1
        self._next_run = 1
        self._next_request = 1
        self._planning = 0
        self.run: MotionRun | None = None
        self.last_result: MotionResult | None = None
        self.results: deque[MotionResult] = deque(maxlen=20)
        self.last_state: JointState | None = None
        self.last_setpoint: Setpoint | None = None
        self.hold_rad: np.ndarray | None = None
        self.hal_status: dict[str, Any] = {
            "backend": None,
            "lifecycle": "unconfigured",
            "error": None,
            "link": None,
            "streams": True,
        }
        self.rt_info: dict[str, Any] = {}
        self._replies: dict[int, tuple[threading.Event, dict]] = {}
        self.tick_stats = TickStats()  # every tick since pickd started
        self.on_state = None  # callable(status text) on every state change (systemd STATUS=)
        self.on_record_closed = None  # callable(path) once a record file is complete (retention)
        self.on_tick = None  # callable(wake_ns) per tick sample (systemd's watchdog)
        self._closing: list[threading.Thread] = []
        if start_in_fault:
            self.state, self.fault_reason = State.FAULT, start_in_fault

    # --- helpers --------------------------------------------------------------------------------
    def _event(self, event: str, level: str = "info", t_ns: int | None = None, **fields: Any) -> None:
        if self.log is not None:
            log = {"warning": self.log.warning, "error": self.log.error}.get(level, self.log.info)
            log(event, **fields)
        run = self.run
        if run is not None and run.recorder is not None:
            run.recorder.event(t_ns or time.monotonic_ns(), event, level, **fields)

    def _set_state(self, new: State, **fields: Any) -> None:
        if new != self.state:
            old = self.state
            self.state = new
            self._event("state", from_state=old.value, to_state=new.value, **fields)
            if self.on_state is not None:
                self.on_state(self.describe_state())

    def describe_state(self) -> str:
        text = self.visible_state.value
        return f"{text}: {self.fault_reason}" if self.state == State.FAULT and self.fault_reason else text

    def join_records(self, timeout_s: float = 10.0) -> None:
        """Wait until every record file is finished (summary and footer written)."""
        for t in list(self._closing):
            t.join(timeout_s)

    @property
    def at_rest(self) -> bool:
        st = self.last_state
        moving = self.run is not None and self.run.phase != Phase.DONE
        return (
            st is not None
            and not moving
            and not st.moving
            and bool(np.all(np.abs(st.velocity_rad_s) < self.settings.at_rest_rad_s))
        )

    @property
    def visible_state(self) -> State:
        if self.state == State.IDLE and self._planning:
            return State.PLANNING
        return self.state

    def _send(self, cmd) -> None:
        if self.rt is None:
            raise RequestError("not_ready", "the real-time loop is not running")
        try:
            self.rt.send(cmd)
        except RtGone as exc:
            raise RequestError("not_ready", str(exc)) from None

    def _request(self, make, timeout_s: float, what: str) -> dict:
        """Send a command that the tick answers; wait for its answer."""
        with self._lock:
            rid = self._next_request
            self._next_request += 1
            done, reply = threading.Event(), {}
            self._replies[rid] = (done, reply)
        try:
            self._send(make(rid))
            if not done.wait(timeout_s):
                raise RequestError(
                    "timeout", f"the real-time loop did not {what} within {timeout_s:.1f} s (is it running?)"
                )
        finally:
            with self._lock:
                self._replies.pop(rid, None)
        return reply

    # --- from the real-time side (its pump thread, or the inline loop thread) ------------------------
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
        if self.on_tick is not None:
            self.on_tick(int(r["wake_ns"]))

    def on_rt_event(self, ev: m.Event) -> None:
        f = ev.fields
        with self._lock:
            if ev.name == "accepted" or ev.name == "reset":
                waiter = self._replies.get(f["request_id"])
                if waiter is not None:
                    waiter[1].update(f)
                    waiter[0].set()
                if ev.name == "reset" and f["ok"] and self.state == State.FAULT:
                    self.fault_reason = None
                    self._set_state(State.IDLE, reset=True)
                return
            if ev.name == "run_started":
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
                    self._event("stop", t_ns=ev.t_ns, plan_id=self.run.plan.plan_id)
                if self.state == State.MOVING:
                    self._set_state(State.STOPPING)
                return
            if ev.name == "fault":
                self._fault(f["reason"], ev.t_ns)
                return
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
                }
                return
            if ev.name == "controller_faults":
                if self.last_state is not None:
                    self.last_state = replace(self.last_state, faults=tuple(f["faults"]))
                return
            if ev.name == "ready":
                self.rt_info = dict(f)
            fields = {k: v for k, v in f.items() if k != "level"}
            self._event(ev.name, level=f.get("level", "info"), t_ns=ev.t_ns, **fields)

    def _fault(self, reason: str, t_ns: int | None = None) -> None:
        if self.state == State.FAULT and self.fault_reason:
            return
        self.fault_reason = reason
        if self.run is not None:
            self.run.fault = reason
        self._event("fault", level="error", t_ns=t_ns, reason=reason)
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
            run = self.run
            if run is not None:
                self._finish_run(
                    {
                        "run_id": run.run_id,
                        "outcome": "fault",
                        "measured_s": None,
                        "final_error_counts": [],
                        "fault": run.fault or reason,
                    }
                )
            self.hal_status = dict(self.hal_status, lifecycle="error", error=reason)

    def _finish_run(self, f: dict) -> None:
        run = self.run
        if run is None or run.run_id != f["run_id"]:
            return
        traj = run.plan.plan.trajectory
        result = MotionResult(
            run.plan.plan_id,
            run.plan.label,
            traj.motion_time_s,
            f["measured_s"],
            list(f["final_error_counts"]),
            f["outcome"],
            f["fault"],
            str(run.recorder.path) if run.recorder else None,
            len(traj.segments),
        )
        self._event("motion_end", **{k: v for k, v in result.to_dict().items() if k != "record"})
        self.run = None
        self.last_result = result
        self.results.append(result)
        if self.state in (State.MOVING, State.STOPPING):
            self._set_state(State.IDLE)
        if run.recorder is not None:  # finishing the file joins its writer: not on the pump thread
            recorder = run.recorder

            def close() -> None:
                recorder.close()
                if self.on_record_closed is not None:
                    self.on_record_closed(recorder.path)

            t = threading.Thread(target=close, name="mcap-close", daemon=True)
            self._closing = [c for c in self._closing if c.is_alive()] + [t]
            t.start()

    # --- requests (server threads) ------------------------------------------------------------
    def loop_figures(self) -> LoopFigures:
        with self._lock:
            return self.tick_stats.figures()

    def status(self) -> dict[str, Any]:
        with self._lock:
            st, sp = self.last_state, self.last_setpoint
            out: dict[str, Any] = {
                "state": self.visible_state.value,
                "fault": self.fault_reason,
                "scene": {
                    "name": self.scene.name,
                    "version": self.scene_version,
                    "fruits": [f.name for f in self.scene.fruits],
                },
                "hal": {
                    "backend": self.hal_status["backend"],
                    "lifecycle": self.hal_status["lifecycle"],
                    "error": self.hal_status["error"],
                    **({"link": self.hal_status["link"]} if self.hal_status.get("link") is not None else {}),
                },
                "at_rest": self.at_rest,
                "plans": list(self.plans)[-10:],
            }
            if st is not None:
                out["position_deg"] = _deg(st.position_rad)
                out["velocity_deg_s"] = _deg(st.velocity_rad_s)
                out["in_position"] = st.in_position
                out["controller_faults"] = list(st.faults)
            if self.hold_rad is not None:
                out["setpoint_deg"] = _deg(self.hold_rad if sp is None else sp.position_rad)
            run = self.run
            if run is not None:
                traj = run.plan.plan.trajectory
                out["motion"] = {
                    "plan_id": run.plan.plan_id,
                    "segment": run.segment + 1,
                    "segments": len(traj.segments),
                    "phase": run.phase.value,
                    "elapsed_s": (time.monotonic_ns() - run.start_ns) * 1e-9,
                    "computed_s": traj.motion_time_s,
                }
            if self.last_result is not None:
                out["last_result"] = self.last_result.to_dict()
        if self.rt is not None:
            s = self.loop_figures()
            out["loop"] = {
                "rate_hz": self.settings.rate_hz,
                "scheduling": self.rt_info.get("scheduling", "unknown"),
                "memory": self.rt_info.get("memory", "unknown"),
                "pid": self.rt_info.get("pid"),
                "ticks": s.ticks,
                "overruns": s.overruns,
                "missed_deadlines": s.missed_deadlines,
                "dropped_samples": s.dropped_samples,
                "lateness_p50_us": s.lateness_p50_us,
                "lateness_p99_us": s.lateness_p99_us,
                "lateness_max_us": round(s.lateness_max_us, 1),
                "work_p50_us": s.work_p50_us,
                "work_p99_us": s.work_p99_us,
                "work_max_us": round(s.work_max_us, 1),
            }
        return out

    def set_scene(self, scene: Scene, scene_dict: dict) -> dict[str, Any]:
        """Replace the scene (from a vision system); plans made for the old one go stale."""
        from daemon.core.collision import CollisionWorld

        world = CollisionWorld(self.profile, scene)  # raises InputError for a scene the robot cannot stand in
        with self._lock:
            if self.state in (State.MOVING, State.STOPPING):
                raise RequestError("busy", f"scene.set refused: the arm is {self.state.value}")
            self.scene, self._scene_dict = scene, scene_dict
            self.scene_version += 1
            self._event(
                "scene",
                name=scene.name,
                version=self.scene_version,
                obstacles=len(scene.obstacle_names),
                fruits=len(scene.fruits),
            )
            warning = None
            if self.hold_rad is not None:
                contact = world.contact(self.hold_rad)
                if contact is not None:
                    warning = f"the arm's current configuration violates the new scene: {contact.describe()}"
            return {"name": scene.name, "version": self.scene_version, "warning": warning}

    def current_start(self) -> np.ndarray:
        """Where the next motion will start: the goal of the motion under way (so the next pick
        is planned while this one moves), else where the arm is held."""
        with self._lock:
            run = self.run
            if run is not None and run.fault is None and not run.stop_requested:
                return run.goal_rad.copy()
            if self.hold_rad is None:
                raise RequestError("not_ready", "the hardware has not reported a position yet")
            return self.hold_rad.copy()

    def plan(
        self,
        target: Target,
        start_rad: np.ndarray | None = None,
        seed: int = 0,
        label: str = "",
        timeout_s: float = 120.0,
    ) -> StoredPlan:
        """Plan in the worker process (blocks this server thread, never the loop)."""
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"plan refused: in FAULT ({self.fault_reason}); reset first")
            start = self.current_start() if start_rad is None else np.asarray(start_rad, dtype=float)
            key = (self.scene.name, self.scene_version)
            scene_dict = self._scene_dict
            self._planning += 1
        try:
            future: Future = self.worker.submit(key, scene_dict, start, target, seed)
            plan: PickPlan = future.result(timeout=timeout_s)
            table = (
                build_table(plan.trajectory, 1.0 / self.settings.rate_hz)
                if plan.trajectory.segments
                else SetpointTable(1.0 / self.settings.rate_hz, ())
            )
        finally:
            with self._lock:
                self._planning -= 1
        with self._lock:
            pid = f"p{self._next_plan}"
            self._next_plan += 1
            stored = StoredPlan(pid, plan, key, label or pid, table)
            self.plans[pid] = stored
            while len(self.plans) > 50:
                self.plans.popitem(last=False)
        if not self.hal_status.get("streams", True) and plan.trajectory.segments:
            # Program mode: the plan's points go to the controller now (while the arm may still be
            # moving), so executing it only starts it. Best effort: a refusal shows when it runs.
            try:
                self._send(m.Stage(pid, plan.trajectory))
            except RequestError:
                pass
        return stored

    def execute(self, plan_id: str, wait_s: float = 2.0) -> StoredPlan:
        """Start a stored plan; refused for another scene, another start, or when not idle."""
        with self._lock:
            stored = self.plans.get(plan_id)
            if stored is None:
                raise RequestError(
                    "unknown_plan", f"plan {plan_id!r} does not exist (known: {', '.join(self.plans) or 'none'})"
                )
            if self.state != State.IDLE or self.run is not None:
                raise RequestError(
                    "busy" if self.state != State.FAULT else "fault",
                    f"execute refused: the supervisor is {self.state.value}"
                    + (f" ({self.fault_reason}); reset first" if self.state == State.FAULT else ""),
                )
            key = (self.scene.name, self.scene_version)
            if stored.scene_key != key:
                raise RequestError(
                    "stale_plan",
                    f"plan {plan_id} was made for scene {stored.scene_key[0]!r} version "
                    f"{stored.scene_key[1]}; the current scene is {key[0]!r} version {key[1]}",
                )
            start = stored.plan.start_rad
            here = self.hold_rad
            tol = math.radians(self.settings.start_tolerance_deg)
            if here is None or np.max(np.abs(start - here)) > tol:
                raise RequestError(
                    "stale_plan",
                    f"plan {plan_id} starts at {_deg(start)} deg but the arm is at "
                    f"{_deg(here) if here is not None else 'unknown'} deg (tolerance "
                    f"{self.settings.start_tolerance_deg} deg)",
                )
            if len(stored.plan.waypoints_rad) < 2:
                raise RequestError("nothing_to_do", f"plan {plan_id} has no motion: the arm is already at its goal")
            run_id = self._next_run
            self._next_run += 1
            recorder = self._open_record(stored)
            self.run = MotionRun(stored, run_id, recorder, time.monotonic_ns())
        try:
            reply = self._request(
                lambda rid: m.Execute(rid, run_id, plan_id, stored.plan.trajectory, stored.table),
                wait_s,
                "accept the motion",
            )
        except RequestError:
            self._drop_run(run_id, "not accepted")
            raise
        if not reply.get("started"):
            self._drop_run(run_id, reply.get("reason") or "refused")
            raise RequestError("busy", f"execute refused: {reply.get('reason') or 'another motion started first'}")
        return stored

    def _open_record(self, stored: StoredPlan) -> RunRecorder | None:
        if self.settings.record_dir is None:
            return None
        name = time.strftime("%Y%m%d-%H%M%S") + f"-{stored.plan_id}.mcap"
        recorder = RunRecorder(
            Path(self.settings.record_dir) / name,
            {
                "plan_id": stored.plan_id,
                "label": stored.label,
                "scene": stored.scene_key[0],
                "scene_version": stored.scene_key[1],
                "robot": self.profile.name,
                "loop_rate_hz": self.settings.rate_hz,
            },
        )
        from daemon.core.wire import plan_to_dict

        recorder.plan(time.monotonic_ns(), {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)})
        return recorder

    def _drop_run(self, run_id: int, reason: str) -> None:
        """A run the tick did not start: no result, its record finished with the reason."""
        with self._lock:
            run = self.run
            if run is None or run.run_id != run_id:
                return
            self.run = None
        if run.recorder is not None:
            run.recorder.event(time.monotonic_ns(), "not_started", "warning", reason=reason)
            run.recorder.close()

    def stop(self) -> dict[str, Any]:
        try:
            self._send(m.Stop())
        except RequestError:
            pass
        with self._lock:
            return {"state": self.visible_state.value}

    def reset(self) -> dict[str, Any]:
        with self._lock:
            if self.state != State.FAULT:
                return {"state": self.visible_state.value, "reset": False, "reason": "not in FAULT"}
        reply = self._request(lambda rid: m.Reset(rid), 15.0, "handle the reset")
        if not reply.get("ok"):
            reason = reply.get("reason") or "reset refused"
            raise RequestError("not_at_rest" if "not at rest" in reason else "reset_refused", reason)
        with self._lock:
            if self.state == State.FAULT:  # the tick's answer and its event come together
                self.fault_reason = None
                self._set_state(State.IDLE, reset=True)
            return {"state": self.visible_state.value, "reset": True}

    def home(self, seed: int = 0) -> StoredPlan:
        stored = self.plan(JointTarget(self.profile.home_rad.copy()), seed=seed, label="home")
        return self.execute(stored.plan_id)

    def configure(self, settings: MotionSettings) -> None:
        """New motion settings (SIGHUP); the tick gets its part."""
        self.settings = settings
        try:
            self._send(m.Configure(settings.realtime()))
        except RequestError:
            pass
