"""The supervisor: pickd's state machine, and the tick the real-time loop runs.

States: IDLE, PLANNING (a plan is being computed while idle), MOVING, STOPPING, FAULT.

    IDLE --plan--> PLANNING --done--> IDLE --execute--> MOVING --at goal, settled--> IDLE
    MOVING --stop--> STOPPING --at rest--> IDLE
    any --fault--> FAULT (the arm decelerates along its line) --reset, at rest--> IDLE

Control requests (execute, stop, reset) come from server threads; they are validated under the
lock and handed to the loop thread, which applies them at the start of its next tick. Planning
runs in the worker process, so the tick never waits for it.

Each tick: sample the trajectory, write the setpoint through the HAL (which enforces the
limits), read the state, check the controller's faults and the following error per joint,
record both, and at each via point hold until the controller reports in-position.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from concurrent.futures import Future
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from daemon.errors import PickdError
from daemon.executor import Executor, Phase, ProgramExecutor, SettleTimeout, Setpoint
from daemon.pick import JointTarget, PickPlan, Target
from daemon.record import RunRecorder
from daemon.scene import Scene
from hal import Hardware, HardwareError, JointCommand, JointState, Lifecycle, LimitViolation


class State(str, Enum):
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


@dataclass
class MotionRun:
    plan: StoredPlan
    executor: Executor | ProgramExecutor  # ProgramExecutor: the controller runs the trajectory itself
    recorder: RunRecorder | None
    start_ns: int
    goal_counts: np.ndarray
    seq: int = 0
    arrival_ns: int | None = None
    fault: str | None = None
    stop_requested: bool = False
    done_ns: int | None = None  # when the executor finished; the run ends once the arm is at rest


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
    record_realtime_priority: int = 0  # the MCAP writer's SCHED_FIFO priority (pickd: 1 with a real-time loop)


def _deg(q) -> list[float]:
    return [round(math.degrees(float(v)), 4) for v in q]


class Supervisor:
    def __init__(self, profile, scene: Scene, hal: Hardware, worker, settings: MotionSettings = MotionSettings(),
                 log=None, scene_dict: dict | None = None, start_in_fault: str | None = None):
        self.profile = profile
        self.hal = hal
        self.worker = worker
        self.settings = settings
        self.log = log
        self._lock = threading.RLock()
        self._inbox: deque = deque()
        self.state = State.IDLE
        self.fault_reason: str | None = None
        self.scene = scene
        self._scene_dict = scene_dict if scene_dict is not None else scene.to_dict()
        self.scene_version = 1
        self.plans: OrderedDict[str, StoredPlan] = OrderedDict()
        self._next_plan = 1
        self._planning = 0
        self.run: MotionRun | None = None
        self.last_result: MotionResult | None = None
        self.results: deque[MotionResult] = deque(maxlen=20)
        self.last_state: JointState | None = None
        self.last_setpoint: Setpoint | None = None
        self.hold_rad: np.ndarray | None = None
        self.faults_seen: set[str] = set()
        self.loop = None  # set by the daemon: for status
        self._now_ns: int | None = None  # the current tick's time (a fault's stop ramp starts there)
        self.on_state = None  # callable(status text) on every state change (systemd STATUS=)
        self.on_record_closed = None  # callable(path) once a record file is complete (retention)
        self._closing: list[threading.Thread] = []
        self._zero = np.zeros(profile.dof)
        if start_in_fault:
            self.state, self.fault_reason = State.FAULT, start_in_fault
        if hasattr(hal, "on_event"):  # link events (mostly anomalies): logged and recorded, counted by the HAL
            hal.on_event = lambda event, level="warning", **fields: self._event(event, level=level, **fields)

    # --- helpers --------------------------------------------------------------------------------
    def _event(self, event: str, level: str = "info", **fields: Any) -> None:
        if self.log is not None:
            getattr(self.log, "warning" if level == "warning" else "error" if level == "error" else "info")(event, **fields)
        run = self.run  # other threads report events too (the HAL's reader, the server): read it once
        if run is not None and run.recorder is not None:
            run.recorder.event(time.monotonic_ns(), event, level, **fields)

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
        moving = self.run is not None and not self.run.executor.done
        # The controller's own judgement first; the measured velocity dithers by about a count per
        # filter time at rest, so its threshold sits above that.
        return (st is not None and not moving and not st.moving
                and bool(np.all(np.abs(st.velocity_rad_s) < self.settings.at_rest_rad_s)))

    @property
    def visible_state(self) -> State:
        if self.state == State.IDLE and self._planning:
            return State.PLANNING
        return self.state

    # --- requests (server threads) ------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self._lock:
            st, sp = self.last_state, self.last_setpoint
            out: dict[str, Any] = {
                "state": self.visible_state.value, "fault": self.fault_reason,
                "scene": {"name": self.scene.name, "version": self.scene_version,
                          "fruits": [f.name for f in self.scene.fruits]},
                "hal": {"backend": self.hal.backend, "lifecycle": self.hal.lifecycle.value,
                        "error": self.hal.error_reason,
                        **({"link": self.hal.stats()} if hasattr(self.hal, "stats") else {})},
                "at_rest": self.at_rest, "plans": list(self.plans)[-10:],
            }
            if st is not None:
                out["position_deg"] = _deg(st.position_rad)
                out["velocity_deg_s"] = _deg(st.velocity_rad_s)
                out["in_position"] = st.in_position
                out["controller_faults"] = list(st.faults)
            if self.hold_rad is not None:
                out["setpoint_deg"] = _deg(self.hold_rad if sp is None else sp.position_rad)
            run = self.run  # the loop thread may end it meanwhile: read it once
            if run is not None:
                ex = run.executor
                out["motion"] = {"plan_id": run.plan.plan_id, "segment": ex.segment + 1,
                                 "segments": len(ex.traj.segments), "phase": ex.phase.value,
                                 "elapsed_s": (time.monotonic_ns() - run.start_ns) * 1e-9,
                                 "computed_s": ex.traj.motion_time_s}
            if self.last_result is not None:
                out["last_result"] = self.last_result.to_dict()
            if self.loop is not None:
                s = self.loop.stats()
                out["loop"] = {"rate_hz": 1e9 / self.loop.period_ns, "scheduling": self.loop.scheduling,
                               "ticks": s.ticks, "overruns": s.overruns,
                               "missed_deadlines": s.missed_deadlines, "lateness_p99_us": round(s.lateness_p99_us, 1)}
            return out

    def set_scene(self, scene: Scene, scene_dict: dict) -> dict[str, Any]:
        """Replace the scene (from a vision system); plans made for the old one go stale."""
        from daemon.collision import CollisionWorld

        world = CollisionWorld(self.profile, scene)  # raises InputError for a scene the robot cannot stand in
        with self._lock:
            if self.state in (State.MOVING, State.STOPPING):
                raise RequestError("busy", f"scene.set refused: the arm is {self.state.value}")
            self.scene, self._scene_dict = scene, scene_dict
            self.scene_version += 1
            self._event("scene", name=scene.name, version=self.scene_version, obstacles=len(scene.obstacle_names),
                        fruits=len(scene.fruits))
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
                return run.executor.goal_rad.copy()
            if self.hold_rad is None:
                raise RequestError("not_ready", "the hardware has not reported a position yet")
            return self.hold_rad.copy()

    def plan(self, target: Target, start_rad: np.ndarray | None = None, seed: int = 0, label: str = "",
             timeout_s: float = 120.0) -> StoredPlan:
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
        finally:
            with self._lock:
                self._planning -= 1
        with self._lock:
            pid = f"p{self._next_plan}"
            self._next_plan += 1
            stored = StoredPlan(pid, plan, key, label or pid)
            self.plans[pid] = stored
            while len(self.plans) > 50:
                self.plans.popitem(last=False)
        self._stage(stored)
        return stored

    def _stage(self, stored: StoredPlan) -> None:
        """Program mode: the plan's points go to the controller now (while the arm may still be
        moving), so that executing it only starts it. Best effort: a refusal shows when it runs."""
        if self.hal.streams_setpoints or self.hal.lifecycle != Lifecycle.ACTIVE:
            return
        try:
            self.hal.stage_trajectory(stored.plan_id, stored.plan.trajectory)
        except HardwareError as exc:
            self._event("stage_refused", level="warning", plan_id=stored.plan_id, error=str(exc))

    def execute(self, plan_id: str, wait_s: float = 2.0) -> StoredPlan:
        """Start a stored plan; refused for another scene, another start, or when not idle."""
        with self._lock:
            stored = self.plans.get(plan_id)
            if stored is None:
                raise RequestError("unknown_plan", f"plan {plan_id!r} does not exist (known: {', '.join(self.plans) or 'none'})")
            if self.state != State.IDLE:
                raise RequestError("busy" if self.state != State.FAULT else "fault",
                                   f"execute refused: the supervisor is {self.state.value}"
                                   + (f" ({self.fault_reason}); reset first" if self.state == State.FAULT else ""))
            key = (self.scene.name, self.scene_version)
            if stored.scene_key != key:
                raise RequestError("stale_plan", f"plan {plan_id} was made for scene {stored.scene_key[0]!r} version "
                                                 f"{stored.scene_key[1]}; the current scene is {key[0]!r} version {key[1]}")
            start = stored.plan.start_rad
            here = self.hold_rad
            tol = math.radians(self.settings.start_tolerance_deg)
            if here is None or np.max(np.abs(start - here)) > tol:
                raise RequestError("stale_plan", f"plan {plan_id} starts at {_deg(start)} deg but the arm is at "
                                                 f"{_deg(here) if here is not None else 'unknown'} deg (tolerance "
                                                 f"{self.settings.start_tolerance_deg} deg)")
            if len(stored.plan.waypoints_rad) < 2:
                raise RequestError("nothing_to_do", f"plan {plan_id} has no motion: the arm is already at its goal")
            accepted = threading.Event()
            outcome: dict[str, Any] = {}
            self._inbox.append(("execute", (stored, outcome), accepted))
        if not accepted.wait(wait_s):
            raise RequestError("timeout", "the real-time loop did not accept the motion (is it running?)")
        if not outcome.get("started"):
            raise RequestError("busy", f"execute refused: {outcome.get('reason', 'another motion started first')}")
        return stored

    def stop(self) -> dict[str, Any]:
        with self._lock:
            self._inbox.append(("stop", None, None))
            return {"state": self.visible_state.value}

    def reset(self) -> dict[str, Any]:
        done = threading.Event()
        result: dict[str, Any] = {}
        with self._lock:
            if self.state != State.FAULT:
                return {"state": self.visible_state.value, "reset": False, "reason": "not in FAULT"}
            self._inbox.append(("reset", result, done))
        if not done.wait(2.0):
            raise RequestError("timeout", "the real-time loop did not handle the reset (is it running?)")
        if not result.get("ok"):
            reason = result.get("reason", "reset refused")
            raise RequestError("not_at_rest" if "not at rest" in reason else "reset_refused", reason)
        return {"state": self.visible_state.value, "reset": True}

    def home(self, seed: int = 0) -> StoredPlan:
        stored = self.plan(JointTarget(self.profile.home_rad.copy()), seed=seed, label="home")
        return self.execute(stored.plan_id)

    # --- the tick (loop thread) ----------------------------------------------------------------
    def _start_run(self, stored: StoredPlan, now_ns: int) -> None:
        traj = stored.plan.trajectory
        streaming = self.hal.streams_setpoints
        ex = (Executor if streaming else ProgramExecutor)(traj, self.settings.settle_timeout_s)
        ex.start(now_ns * 1e-9)
        recorder = None
        if self.settings.record_dir is not None:
            name = time.strftime("%Y%m%d-%H%M%S") + f"-{stored.plan_id}.mcap"
            recorder = RunRecorder(Path(self.settings.record_dir) / name,
                                   {"plan_id": stored.plan_id, "label": stored.label, "scene": stored.scene_key[0],
                                    "scene_version": stored.scene_key[1], "robot": self.profile.name},
                                   realtime_priority=self.settings.record_realtime_priority)
            from daemon.wire import plan_to_dict
            recorder.plan(now_ns, {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)})
        goal_counts = np.round(traj.waypoints_rad[-1] / self.profile.rad_per_count).astype(np.int64)
        self.run = MotionRun(stored, ex, recorder, now_ns, goal_counts)
        self._set_state(State.MOVING, plan_id=stored.plan_id, computed_s=round(traj.motion_time_s, 4))
        if not streaming:  # program mode: the whole path goes to the controller now (limits checked)
            try:
                self.hal.run_trajectory(traj, math.radians(self.settings.arrival_tolerance_deg), key=stored.plan_id)
            except LimitViolation as exc:
                self.fault(f"limit: {exc}")
                ex.phase = Phase.DONE
            except HardwareError as exc:
                self.fault(f"hardware: {exc}", hardware=True)
                ex.phase = Phase.DONE

    def fault(self, reason: str, hardware: bool = False) -> None:
        """Protective stop: decelerate along the line, FAULT with the reason, logged."""
        with self._lock:
            if self.state == State.FAULT and self.fault_reason:
                return
            self.fault_reason = reason
            if self.run is not None:
                self.run.fault = reason
                self.run.executor.stop(time.monotonic_ns() * 1e-9 if self._now_ns is None else self._now_ns * 1e-9)
                self._stop_program()
            self._event("fault", level="error", reason=reason)
            self._set_state(State.FAULT, reason=reason)
            if hardware and self.hal.lifecycle == Lifecycle.ACTIVE:
                self.hal.on_error(reason)

    def _stop_program(self) -> None:
        """Program mode: the controller stops along its line (best effort: when the link is gone,
        its own host watchdog stops it)."""
        if not self.hal.streams_setpoints and self.hal.lifecycle in (Lifecycle.ACTIVE, Lifecycle.ERROR):
            try:
                self.hal.stop_trajectory()
            except HardwareError as exc:
                self._event("stop_not_sent", level="warning", error=str(exc))

    def _handle_requests(self, now_ns: int) -> None:
        with self._lock:
            requests = list(self._inbox)
            self._inbox.clear()
        for kind, arg, done in requests:
            if kind == "execute":
                stored, outcome = arg
                if self.state == State.IDLE and self.run is None:
                    self._start_run(stored, now_ns)
                    outcome["started"] = True
                else:
                    outcome["reason"] = f"the supervisor is {self.state.value}" + (
                        f" with motion {self.run.plan.plan_id}" if self.run is not None else "")
                done.set()
            elif kind == "stop":
                if self.run is not None and self.state == State.MOVING:
                    self.run.stop_requested = True
                    self.run.executor.stop(now_ns * 1e-9)
                    self._stop_program()
                    self._event("stop", plan_id=self.run.plan.plan_id)
                    self._set_state(State.STOPPING)
            elif kind == "reset":
                arg.update(self._reset(now_ns))
                done.set()

    def _reset(self, now_ns: int) -> dict[str, Any]:
        """Clear a FAULT: the hardware recovers first (link re-established, controller fault
        cleared, which a moving arm refuses), then a fresh state must show the arm at rest, and
        the arm is held where it really is (after a link loss, the last state is stale)."""
        if self.state != State.FAULT:
            return {"ok": True}
        if self.run is not None:
            return {"ok": False, "reason": "reset refused: the arm is not at rest"}
        if self.hal.lifecycle == Lifecycle.ERROR or (self.last_state is not None and self.last_state.faults):
            if not self.hal.recover():
                return {"ok": False, "reason": "reset refused: the controller did not clear its fault "
                                               f"({self.hal.error_reason or 'link or controller not ready'})"}
        try:
            self.last_state = self.hal.read(now_ns)
        except HardwareError as exc:
            return {"ok": False, "reason": f"reset refused: {exc}"}
        if not self.at_rest:
            return {"ok": False, "reason": "reset refused: the arm is not at rest"}
        self.hold_rad = self.last_state.position_rad.copy()
        self.hal.guard.reset()
        self.faults_seen.clear()
        self.fault_reason = None
        self._set_state(State.IDLE, reset=True)
        return {"ok": True}

    def tick(self, now_ns: int) -> None:
        """One tick; never raises (the loop thread must survive anything): a bug is a FAULT."""
        try:
            self._tick(now_ns)
        except Exception as exc:  # noqa: BLE001 - the arm must be stopped, whatever broke
            if self.log is not None:
                self.log.exception("tick_failed", error=repr(exc))
            try:
                self.fault(f"internal: {type(exc).__name__}: {exc}", hardware=True)
            except Exception:  # noqa: BLE001
                pass

    def _tick(self, now_ns: int) -> None:
        self._now_ns = now_ns
        self._handle_requests(now_ns)
        run = self.run
        if self.hold_rad is None:  # first tick: learn where the arm is, hold it there
            try:
                st = self.hal.read(now_ns)
            except HardwareError as exc:
                self.fault(f"hardware: {exc}", hardware=True)
                return
            self.last_state = st
            self.hold_rad = st.position_rad.copy()
        sp: Setpoint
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
        hw_ok = self.hal.lifecycle == Lifecycle.ACTIVE
        if hw_ok and streaming:
            try:
                self.hal.write(JointCommand(sp.position_rad, sp.velocity_rad_s, sp.acceleration_rad_s2, now_ns))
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
            fresh = set(st.faults) - self.faults_seen
            if fresh:
                self.faults_seen |= fresh
                self.fault(f"controller: {', '.join(sorted(fresh))}")
            if run is not None and self.state == State.MOVING:
                ref = sp.position_rad if st.reference_rad is None else st.reference_rad
                err = np.abs(ref - st.position_rad)
                over = np.nonzero(err > self.profile.following_error_max_rad)[0]
                if over.size:
                    i = int(over[0])
                    self.fault(f"following error: joint {i + 1} is {math.degrees(err[i]):.2f} deg from its setpoint "
                               f"(limit {math.degrees(self.profile.following_error_max_rad[i]):.1f} deg)")
        if run is not None:
            if run.recorder is not None:
                run.recorder.setpoint(now_ns, run.seq, sp)
                if st is not None:
                    run.recorder.state(now_ns, run.seq, st)
            run.seq += 1
            if st is not None and st.program is not None:  # the controller's own arrival stamp
                run.arrival_ns = st.program.arrived_ns
            elif st is not None:
                # Not before the setpoints got there: the arm passing within the band while still
                # decelerating (~19 ms early at 0.05 deg) is not an arrival.
                far = np.max(np.abs(st.position_rad - run.executor.goal_rad)) > math.radians(self.settings.arrival_tolerance_deg)
                arrived = not far and run.executor.reference_at_goal
                run.arrival_ns = (run.arrival_ns or now_ns) if arrived else None
            if run.executor.done:
                run.done_ns = run.done_ns or now_ns
                waited = (now_ns - run.done_ns) * 1e-9
                if st is None or self.at_rest or waited > self.settings.rest_timeout_s:
                    if not (st is None or self.at_rest):
                        self._event("not_at_rest", level="warning", waited_s=round(waited, 3))
                    self._finish_run(run, st, now_ns)

    def _finish_run(self, run: MotionRun, st: JointState | None, now_ns: int) -> None:
        ex = run.executor
        err = [] if st is None else [int(v) for v in np.abs(run.goal_counts - st.counts)]
        if run.fault is not None:
            outcome = "fault"
        elif run.stop_requested:
            outcome = "stopped"
        else:
            outcome = "done"
        measured = None
        if outcome == "done" and run.arrival_ns is not None:
            measured = (run.arrival_ns - run.start_ns) * 1e-9
        result = MotionResult(run.plan.plan_id, run.plan.label, ex.traj.motion_time_s, measured, err, outcome,
                              run.fault, str(run.recorder.path) if run.recorder else None, len(ex.traj.segments))
        self._event("motion_end", **{k: v for k, v in result.to_dict().items() if k != "record"})
        self.run = None
        self.last_result = result
        self.results.append(result)
        if st is not None:
            self.hold_rad = st.position_rad.copy() if outcome != "done" else ex.goal_rad.copy()
        if self.state in (State.MOVING, State.STOPPING):
            self._set_state(State.IDLE)
        if run.recorder is not None:  # finishing the file joins its writer: not on the loop thread
            recorder = run.recorder

            def close() -> None:
                recorder.close()
                if self.on_record_closed is not None:
                    self.on_record_closed(recorder.path)

            t = threading.Thread(target=close, name="mcap-close", daemon=True)
            self._closing = [c for c in self._closing if c.is_alive()] + [t]
            t.start()
