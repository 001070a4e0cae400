"""The supervisor: pickd's state machine, on the far side of the real-time hand-off.

States: IDLE, PLANNING (a plan is being computed while idle), MOVING, STOPPING, PAUSED, FAULT.

    IDLE --plan--> PLANNING --done--> IDLE --execute--> MOVING --at goal, settled--> IDLE
    MOVING --stop--> STOPPING --at rest--> IDLE
    MOVING --pause--> STOPPING --at rest--> PAUSED --resume--> MOVING (daemon/runtime/pause.py)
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

import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import replace
from typing import Any

import numpy as np

from daemon.core.pick import JointTarget, PickPlan, Target
from daemon.core.retime import Bounds, check_override, retime_plan
from daemon.core.scene import Scene
from daemon.rt import messages as m
from daemon.rt.executor import Setpoint
from daemon.rt.link import RtGone
from daemon.rt.outcomes import Refusal
from daemon.rt.stats import TickStats
from daemon.rt.table import build_table
from daemon.runtime import execute, pause, retiming, scene_update
from daemon.runtime.cycle import CycleRunner, CycleRunSettings
from daemon.runtime.follow import RtFollower
from daemon.runtime.plans import PlanStore
from daemon.runtime.requests import GripEndings, TickRequests
from daemon.runtime.runs import MotionResult, MotionRun, StoredPlan
from daemon.runtime.state import HAL_NOT_REPORTED, MotionSettings, RequestError, State
from daemon.runtime.status import arm_status, with_cycle_and_loop
from hal import JointState

__all__ = ["MotionResult", "MotionRun", "MotionSettings", "RequestError", "State", "StoredPlan", "Supervisor"]


class Supervisor(RtFollower):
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
        self.scene_dict = scene_dict if scene_dict is not None else scene.to_dict()
        self.scene_version = 1
        self.scene_edits = threading.Lock()  # one scene.update at a time: each edits the one before
        self.plans = PlanStore()
        self._next_run = 1
        self._planning = 0
        self.run: MotionRun | None = None
        self.queued_runs: deque[MotionRun] = deque()  # on the controller's queue, behind self.run
        self.last_result: MotionResult | None = None
        self.results: deque[MotionResult] = deque(maxlen=20)
        self.last_state: JointState | None = None
        self.last_setpoint: Setpoint | None = None
        self.hold_rad: np.ndarray | None = None
        self._at_rest = False
        self.hal_status: dict[str, Any] = dict(HAL_NOT_REPORTED)  # the tick's "hal" events replace it
        self.rt_info: dict[str, Any] = {}
        self.requests = TickRequests(self._send)  # what the tick answers, by request id
        self._run_ended = threading.Condition(self._lock)  # notified at every run's end
        self.grip_endings = GripEndings()
        self.gripper_state: str | None = None
        self.cycle = None  # daemon.runtime.cycle.CycleRunner: the pick cycle under way, or the last one
        self.cycle_settings = CycleRunSettings()
        self.now_ns = time.monotonic_ns  # the tick's clock (a test rig's simulated one)
        self._next_cycle = 0
        self.picked_fruits: set[str] = set()  # picked since the scene was set: no longer on the plant
        self.tick_stats = TickStats()  # every tick since pickd started
        self.on_state = None  # callable(status text) on every state change (systemd STATUS=)
        self.on_record_closed = None  # callable(path) once a record file is complete (retention)
        self.on_tick = None  # callable(wake_ns) per tick sample (systemd's watchdog)
        # An observer of every tick sample and event (the live view): .sample(t_ns, seq, sp, st)
        # and .event(t_ns, event, level, fields), both cheap and never blocking.
        self.observer = None
        self._closing: list[threading.Thread] = []
        self.pausing: pause.Pausing | None = None  # a pause asked for, the arm braking
        self.paused: pause.Paused | None = None  # PAUSED: what resume runs
        self.unpaused = threading.Condition(self._lock)  # notified when a pause ends (resume, stop)
        self.speed_override = 1.0  # every plan is timed at it (daemon.core.retime)
        if start_in_fault:
            self.state, self.fault_reason = State.FAULT, start_in_fault

    # --- helpers --------------------------------------------------------------------------------
    def record_event(
        self, event: str, level: str = "info", t_ns: int | None = None, record_of=None, **fields: Any
    ) -> None:
        """Into the log, the live view, the cycle's record and the record of `record_of` (default:
        the run under way)."""
        if self.log is not None:
            log = {"warning": self.log.warning, "error": self.log.error}.get(level, self.log.info)
            log(event, **fields)
        run = self.run if record_of is None else record_of
        if run is not None and run.recorder is not None:
            run.recorder.event(t_ns or time.monotonic_ns(), event, level, **fields)
        if self.observer is not None:
            self.observer.event(t_ns or time.monotonic_ns(), event, level, fields)
        cycle = self.cycle
        if cycle is not None and cycle.recording:
            cycle.recorder.event(t_ns or time.monotonic_ns(), event, level, **fields)

    def _set_state(self, new: State, **fields: Any) -> None:
        if new != self.state:
            old = self.state
            self.state = new
            self.record_event("state", from_state=old.value, to_state=new.value, **fields)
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
        """The tick's judgement in its latest sample (RtController.at_rest)."""
        return self._at_rest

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

    # --- requests (server threads); what the real-time side reports is in RtFollower (follow.py) ---
    def status(self) -> dict[str, Any]:
        """What `pickctl status` shows (daemon/runtime/status.py)."""
        with self._lock:
            out = arm_status(self)
        return with_cycle_and_loop(self, out)

    def set_scene(self, scene: Scene, scene_dict: dict, received_ns: int | None = None) -> dict[str, Any]:
        """Replace the scene (a vision system's): the motion under way goes on, or stops on its path
        and is planned again where its path ahead no longer certifies (runtime/scene_update.py)."""
        return scene_update.set_scene(self, scene, scene_dict, received_ns)

    def update_scene(self, put, remove, received_ns: int | None = None) -> dict[str, Any]:
        return scene_update.update_scene(self, put, remove, received_ns)  # scene.update: items put, removed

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
        motion: str = "smooth",
    ) -> StoredPlan:
        """Plan in the worker process (blocks this server thread, never the loop)."""
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"plan refused: in FAULT ({self.fault_reason}); reset first")
            start = self.current_start() if start_rad is None else np.asarray(start_rad, dtype=float)
            key = (self.scene.name, self.scene_version)
            scene_dict = self.scene_dict
            self._planning += 1
        try:
            future: Future = self.worker.submit(key, scene_dict, start, target, seed, motion)
            plan: PickPlan = future.result(timeout=timeout_s)
        finally:
            with self._lock:
                self._planning -= 1
        stored = self.store_plan(plan, key, label)
        self.stage(stored)
        return stored

    def store_plan(self, plan: PickPlan, scene_key: tuple[str, int], label: str = "") -> StoredPlan:
        """Keep a plan (with its setpoint table) under a new id, for execute; timed at the speed
        override, where one is set (the same path, daemon.core.retime)."""
        if self.speed_override != 1.0:
            plan = replace(plan, trajectory=retime_plan(plan.trajectory, Bounds.of(self.profile, self.speed_override)))
        table = build_table(plan.trajectory, 1.0 / self.settings.rate_hz, self.settings.span_s)
        return self.plans.add(plan, scene_key, label, table)

    def stage(self, stored: StoredPlan) -> None:
        """Program mode: the plan's points go to the controller now (while the arm may still be
        moving), so executing it only starts it. Best effort: a refusal shows when it runs."""
        if not self.hal_status.get("streams", True) and stored.plan.trajectory.segments:
            try:
                self._send(m.Stage(stored.plan_id, stored.plan.trajectory))
            except RequestError:
                pass

    @property
    def scene_key(self) -> tuple[str, int]:
        with self._lock:
            return (self.scene.name, self.scene_version)

    def wait_result(self, plan_id: str, timeout_s: float) -> MotionResult:
        """Block until the run of `plan_id` has ended; its result."""
        deadline = time.monotonic() + timeout_s
        with self._run_ended:
            while True:
                for r in reversed(self.results):
                    if r.plan_id == plan_id:
                        return r
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RequestError("timeout", f"motion {plan_id} did not end within {timeout_s:.1f} s")
                waited = time.monotonic()
                self._run_ended.wait(min(left, 0.5))
                if self.paused is not None or self.pausing is not None:
                    deadline += time.monotonic() - waited  # a pause stops the clock of the motion's end

    def grip(self, action: str, timeout_s: float = 5.0) -> dict[str, Any]:
        """Open or close the gripper and wait for the outcome: {"outcome": holding | empty | open |
        fault | timeout, "duration_s"}; RequestError when the tick refuses it."""
        return self.wait_grip(self.grip_request(action), action, timeout_s)

    def grip_request(self, action: str, queued: bool = False) -> int:
        """Open or close the gripper (`queued`: after the steps running or queued on the controller,
        see execute); the request id to wait on (wait_grip). RequestError when refused."""
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"gripper {action} refused: in FAULT ({self.fault_reason}); reset first")
            if self.state == State.PAUSED:
                raise RequestError("paused", f"gripper {action} refused: PAUSED; resume or stop first")
        reply = self.requests.ask(lambda rid: m.Grip(rid, action, queued), 2.0, f"accept the gripper's {action}")
        if not reply.get("accepted"):
            raise RequestError("busy", f"gripper {action} refused: {reply.get('reason')}", reply.get("code"))
        return reply["request_id"]

    def wait_grip(self, request_id: int, action: str, timeout_s: float) -> dict[str, Any]:
        """The outcome of a grip request (GripEndings)."""
        return self.grip_endings.wait(request_id, action, timeout_s)

    def _queued_run(self, run_id: int) -> MotionRun | None:
        """The run of that id queued behind the current one, if any."""
        return next((r for r in self.queued_runs if r.run_id == run_id), None)

    @property
    def queues_steps(self) -> bool:
        """The HAL's controller queues motions and gripper actions (program mode on the MK2)."""
        return bool(self.hal_status.get("queues"))

    def execute(self, plan_id: str, wait_s: float = 2.0, queued: bool = False) -> StoredPlan:
        """Start a stored plan; refused for another scene, another start, or when not idle.
        `queued` (a HAL whose controller queues steps): behind the motion running or queued, from
        where that one ends; the controller starts it the moment the step before it is done."""
        return self.execute_stored(self.plans.get(plan_id), wait_s, queued)

    def execute_stored(
        self, stored: StoredPlan, wait_s: float = 2.0, queued: bool = False, resuming=None
    ) -> StoredPlan:
        """execute's work on a plan at hand (daemon/runtime/execute.py); `resuming` (pause.Paused):
        the rest of that paused motion, the one execute PAUSED takes."""
        return execute.execute_stored(self, stored, wait_s, queued, resuming)

    def stop(self) -> dict[str, Any]:
        cycle = self.cycle
        if cycle is not None:
            cycle.cancel("stopped by the operator")
        with self._lock:
            if self.run is not None:
                self.run.stop_requested = True  # as the tick will say: nothing more is asked of this run
            self.pausing = None  # a pause under way becomes this stop
            if self.paused is not None:
                pause.end_paused(self, "stopped", "stopped while paused")
                self._set_state(State.IDLE, stopped_while_paused=True)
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
        reply = self.requests.ask(lambda rid: m.Reset(rid), 15.0, "handle the reset")
        if not reply.get("ok"):
            reason = reply.get("reason") or "reset refused"
            code = reply.get("code")
            raise RequestError("not_at_rest" if code is Refusal.NOT_AT_REST else "reset_refused", reason, code)
        with self._lock:  # the tick's answer made the state IDLE before it woke us (on_rt_event)
            return {"state": self.visible_state.value, "reset": True}

    def pick(self, names: list[str] | None = None, settings: CycleRunSettings | None = None) -> CycleRunner:
        """Start the pick cycle of `names` (default: every fruit of the scene) in its own thread."""
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"pick refused: in FAULT ({self.fault_reason}); reset first")
            if self.cycle is not None and not self.cycle.finished:
                raise RequestError("busy", f"pick refused: cycle {self.cycle.cycle_id} is running")
            if self.state != State.IDLE or self.run is not None:
                raise RequestError("busy", f"pick refused: the supervisor is {self.state.value}")
            chosen, on_plant = self.scene.cycle_fruits(names, self.picked_fruits)
            self._next_cycle += 1
            runner = CycleRunner(self, chosen, self._next_cycle, settings or self.cycle_settings, on_plant=on_plant)
            self.cycle = runner
        runner.start()
        return runner

    def home(self, seed: int = 0) -> StoredPlan:
        stored = self.plan(JointTarget(self.profile.home_rad.copy()), seed=seed, label="home")
        return self.execute(stored.plan_id)

    def pause(self) -> dict[str, Any]:
        """Stop the motion on its path, to be resumed (daemon/runtime/pause.py)."""
        return pause.pause(self)

    def resume(self) -> dict[str, Any]:
        """The paused motion's rest, from where the arm stands, timed again and run."""
        return pause.resume(self)

    def wait_unpaused(self, cancelled) -> None:
        """Block while PAUSED (a pick cycle between its steps); `cancelled()` ends the wait."""
        with self._lock:
            while self.paused is not None and not cancelled():
                self.unpaused.wait(0.2)

    def set_speed(self, override: float) -> dict[str, Any]:
        """The speed override: the same paths timed with the velocity bounds times F and the
        accelerations times F^2 (daemon.core.retime), for every plan to come and a resume's rest,
        and for the motion under way from a row a little ahead (daemon/runtime/retiming.py).
        Refused in FAULT, while stopping, and where the motion under way cannot take it: then
        nothing changes."""
        value = check_override(override)
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"speed refused: in FAULT ({self.fault_reason}); reset first")
            if self.state == State.STOPPING or self.pausing is not None or (self.run and self.run.stop_requested):
                raise RequestError("busy", "speed refused: the motion is stopping")
            moving = self.state == State.MOVING
        reply: dict[str, Any] = {"speed_override": value, "was": self.speed_override}
        if moving:
            reply.update(retiming.retime_running(self, Bounds.of(self.profile, value)))
        with self._lock:
            self.speed_override = value
            self.record_event("speed", override=value, was=reply["was"])
        return reply

    def replace(self, target: Target, seed: int = 0) -> dict[str, Any]:
        """A new goal for the motion under way, handed over without stopping (retiming.py)."""
        with self._lock:
            if self.state == State.FAULT:
                raise RequestError("fault", f"replace refused: in FAULT ({self.fault_reason}); reset first")
        return retiming.replace_running(self, target, seed, Bounds.of(self.profile, self.speed_override))

    def configure(self, settings: MotionSettings) -> None:
        """New motion settings (SIGHUP); the tick gets its part."""
        self.settings = settings
        try:
            self._send(m.Configure(settings.realtime()))
        except RequestError:
            pass
