"""The pick cycle on the running arm: every fruit's motions and gripper actions, in order, with
the planning of the next fruit hidden behind the motions of this one.

    order (worker: lower bounds, daemon.core.cycle.CyclePlanner.estimate)
    plan fruit 1 up to its retreat (exposed: the arm waits for it), start its transfer,
        plan its to-drop meanwhile (_plan_while_moving)
    for each fruit k:
        plan fruit k+1 in the worker, from fruit k's drop, fruit k gone from the plant (pipelined)
        transfer, approach                     (motions: Supervisor.execute, each awaited)
        close  -> holding: go on / empty: open, close again (grasp_attempts in all), then give up
        detach, retreat, to-drop               (the fruit in the gripper)
        open over the crate
    (how a fruit's steps run is a strategy: cycle_steps.StepByStep, each awaited, every motion
    to come staged on a program-mode controller while one runs; or cycle_chain.Chained, all of
    them on the controller's queue at once, in program mode)

A fruit missed `grasp_attempts` times is skipped with the reason: the arm still backs out and
goes to the drop (the plans made with the fruit attached are conservative without it), and the
next fruit is planned again with the missed fruit still on the plant. A fruit whose plan fails
is skipped with the planner's reason. A fault (a motion's, the gripper's) ends the cycle: the
arm is stopped by the tick, the cycle reports where it stopped and why; the operator resets.

Measured per fruit: the planning the arm waited for (`exposed_planning_s`), the time its motions
waited to start after being asked (`exposed_upload_s`: the upload in program mode), each motion
computed and measured, the gripper's own times. A record (MCAP, /events) per cycle carries the
cycle's steps and the gripper's events; each motion keeps its own record as before.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from dataclasses import replace
from pathlib import Path
from typing import Any

from daemon.core.cycle import FruitCycle
from daemon.rt.outcomes import Refusal
from daemon.runtime import pause
from daemon.runtime.cycle_chain import Chained
from daemon.runtime.cycle_gripper import open_first
from daemon.runtime.cycle_report import CycleCancelled, CycleRunSettings, EarlyTransfer, FruitReport, progress
from daemon.runtime.cycle_steps import StepByStep
from daemon.runtime.record import RunRecorder
from daemon.runtime.state import RequestError
from mk2spec.errors import PickdError


class CycleRunner:
    _WAIT_SLICE_S = 0.02  # between two looks at the next fruit's plan while a step runs

    def __init__(
        self,
        sup,
        names: tuple[str, ...],
        cycle_id: int,
        settings: CycleRunSettings = CycleRunSettings(),
        on_plant: tuple[str, ...] | None = None,
    ):
        """`names`: the fruits to pick, `on_plant`: every fruit still there (obstacles while the
        others are picked; default: `names`)."""
        self.sup = sup
        self.names = tuple(names)
        self.on_plant = tuple(self.names if on_plant is None else on_plant)
        self.cycle_id = cycle_id
        self.settings = settings
        self.state = "planning"  # planning | running | done | fault | stopped
        self.reason: str | None = None
        self.order: list[str] = []
        self.reports: dict[str, FruitReport] = {n: FruitReport(n) for n in self.names}
        self.current: tuple[str, str] | None = None  # (fruit, step kind)
        self.started_s = time.monotonic()
        self.ended_s: float | None = None
        self.estimate_s = 0.0
        self._cancel: str | None = None
        self.recorder: RunRecorder | None = None
        self.recording = False
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        # How a fruit's steps run, chosen at the cycle's start: one after the other, each awaited
        # (StepByStep), or all on the controller's queue ahead (Chained: program mode).
        self.picking: StepByStep | Chained = StepByStep(self)
        self._early: EarlyTransfer | None = None  # the fruit's transfer, started before the rest of its plan

    # --- control -------------------------------------------------------------------------------
    def start(self) -> None:
        record_dir = self.sup.settings.record_dir
        if record_dir is not None:
            name = time.strftime("%Y%m%d-%H%M%S") + f"-cycle{self.cycle_id}.mcap"
            self.recorder = RunRecorder(
                Path(record_dir) / name,
                {"cycle_id": str(self.cycle_id), "fruits": ",".join(self.names), "robot": self.sup.profile.name},
                profile=self.sup.profile,
                scene=self.sup.scene,
                now_ns=self.sup.now_ns,
            )
            self.recording = True
        self._thread = threading.Thread(target=self._run, name=f"cycle-{self.cycle_id}", daemon=True)
        self._thread.start()

    def cancel(self, reason: str) -> None:
        self._cancel = self._cancel or reason

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._done.wait(timeout_s)

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    def progress(self) -> dict[str, Any]:
        """The cycle so far, as `status` shows it (cycle_report.progress)."""
        return progress(self)

    # --- the cycle -----------------------------------------------------------------------------
    def record(self, event: str, **fields: Any) -> None:
        self.sup.record_event(event, cycle_id=self.cycle_id, **fields)

    def check(self) -> None:
        if self._cancel:
            raise CycleCancelled(self._cancel)

    def _submit(self, start_rad, name: str, left: list[str], seed: int) -> Future:
        sup = self.sup
        return sup.worker.submit_fruit(
            sup.scene_key, sup.scene_dict, self.settings.cycle, start_rad, name, tuple(left), seed
        )

    def _await_plan(self, future: Future, report: FruitReport, final: bool, exposed: bool = True):
        """The fruit's plan; None when it failed: skipped with the reason when `final`, else
        left pending (it is tried again after the others: a neighbour may have been in the way).
        `exposed`: the wait counts as exposed planning (not while the arm runs the early transfer)."""
        t0 = time.monotonic()
        try:
            fc = future.result(timeout=self.settings.plan_timeout_s)
        except PickdError as exc:
            report.reason = str(exc)
            if final:
                report.outcome = "skipped"
                self.record("fruit_skipped", fruit=report.fruit, reason=report.reason)
            else:
                self.record("fruit_deferred", fruit=report.fruit, reason=report.reason)
            return None
        finally:
            if exposed:
                report.exposed_planning_s += time.monotonic() - t0
        return fc

    def _plan_while_moving(self, here, name: str, others: list[str], seed: int, report: FruitReport, final: bool):
        """A plan the arm waits for, in two parts (daemon.core.cycle.FruitStart): the fruit's steps
        up to its retreat, and its transfer started at once; then the to-drop, planned while the
        transfer uploads and runs (the one motion of a fruit that searches long: up to ~0.15 s of
        the first fruit's plan, before). The arm waits for the first part only, and for the rest
        if it comes after the transfer is over (counted when the transfer's result is noted).
        Returns (the FruitCycle or None when either part fails, as _await_plan) and where the arm
        is then: the transfer runs to its goal even when the rest fails."""
        sup, cycle = self.sup, self.settings.cycle
        begun = self._await_plan(
            sup.worker.submit_fruit_start(sup.scene_key, sup.scene_dict, cycle, here, name, tuple(others), seed),
            report,
            final,
        )
        if begun is None:
            return None, here
        rest = sup.worker.submit_fruit_finish(sup.scene_key, sup.scene_dict, cycle, begun, tuple(others))
        early = None
        kind = "transfer" if begun.approach is not None else "transfer+approach"
        stored = sup.store_plan(begun.transfer, sup.scene_key, f"{name} {kind}")
        try:
            asked_s = time.monotonic()
            self.unpaused(lambda: sup.execute(stored.plan_id, queued=self.settings.chain and sup.queues_steps))
            early = EarlyTransfer(begun.transfer, stored, asked_s)
        except RequestError as exc:
            if exc.code != "nothing_to_do":  # a zero-length transfer (the arm is there already)
                raise
        fc = self._await_plan(rest, report, final, exposed=early is None)
        if early is None:
            return fc, here
        early.rest_ready_s = time.monotonic()
        if fc is None:  # the fruit waits (or is skipped): the transfer still ends, at its pre-grasp
            self._ended(stored, f"{name} {kind}")
            self.record("transfer_without_fruit", fruit=name, plan_id=stored.plan_id, reason=report.reason)
            if begun.back_out is None:
                return None, begun.transfer.goal_rad
            # Flowing, the transfer went on to the grasp: back out along the approach, gripper open.
            back = sup.store_plan(begun.back_out, sup.scene_key, f"{name} back out")
            self.unpaused(lambda: sup.execute(back.plan_id))
            self._ended(back, f"{name} back out")
            return None, begun.back_out.goal_rad
        # The worker's FruitCycle holds a copy of the transfer: the step is the plan that runs.
        self._early = early
        return replace(fc, steps=(replace(fc.steps[0], plan=begun.transfer), *fc.steps[1:])), here

    def _ended(self, stored, what: str) -> None:
        """Wait for a motion the cycle started to end; anything but done is the cycle's fault."""
        result = self.waiting(lambda t: self.sup.wait_result(stored.plan_id, t))
        if result.outcome != "done":
            raise RequestError("fault", f"{what}: the motion ended {result.outcome} ({result.fault})")

    def _run(self) -> None:
        try:
            open_first(self)
            self._cycle()
            self.state = "stopped" if self._cancel else "done"
        except CycleCancelled as exc:
            self.state, self.reason = "stopped", str(exc)
        except RequestError as exc:
            self.state, self.reason = "fault", str(exc)
        except Exception as exc:  # noqa: BLE001 - a cycle's bug must end the cycle, not pickd
            self.state, self.reason = "fault", f"internal: {type(exc).__name__}: {exc}"
        finally:
            sup = self.sup
            if self.state != "done" and (self.picking.steps_left() or sup.run is not None or sup.queued_runs):
                self.sup.stop()  # what this cycle queued on the controller must not run on unwatched
            self.current = None
            self.ended_s = time.monotonic()
            for r in self.reports.values():
                if r.outcome in ("pending", "picking") and self.state != "done":
                    r.outcome, r.reason = ("fault" if r.outcome == "picking" else "pending"), self.reason
            self.record(
                "cycle_end", state=self.state, reason=self.reason, progress={**self.progress(), "state": self.state}
            )
            if self.recorder is not None:
                self.recording = False
                self.recorder.close()
            self._done.set()

    def _cycle(self) -> None:
        sup = self.sup
        start = sup.current_start()
        t0 = time.monotonic()
        order, skipped, self.estimate_s = sup.worker.submit_order(
            sup.scene_key, sup.scene_dict, self.settings.cycle, start, self.names
        ).result(timeout=self.settings.plan_timeout_s)
        ordering_s = time.monotonic() - t0
        for s in skipped:
            self.reports[s.fruit].outcome, self.reports[s.fruit].reason = "skipped", s.reason
            self.record("fruit_skipped", fruit=s.fruit, reason=s.reason)
        self.order = list(order) + [s.fruit for s in skipped]
        self.record("cycle_start", order=list(order), skipped=[s.fruit for s in skipped], estimate_s=self.estimate_s)
        self.state = "running"
        left = list(self.on_plant)  # still on the plant: obstacles
        queue = list(order)
        here = start
        pending: Future | None = None
        first = True
        deferred: set[str] = set()
        picking = self.picking = Chained(self) if self.settings.chain and sup.queues_steps else StepByStep(self)
        while queue:
            self.check()
            name = queue.pop(0)
            report = self.reports[name]
            if first:
                report.exposed_planning_s += ordering_s
                first = False
            fc = picking.take_ahead(name)  # queued while the last fruit moved
            if fc is not None:
                pending = None
            else:
                final = name in deferred or not queue
                others, seed = [n for n in left if n != name], len(self.order) - len(queue)
                if pending is None and self.settings.transfer_first:  # the arm waits for this plan
                    fc, here = self._plan_while_moving(here, name, others, seed, report, final)
                else:
                    fc = self._await_plan(pending or self._submit(here, name, others, seed), report, final)
                pending = None
                if fc is None:
                    if not final:
                        deferred.add(name)
                        queue.append(name)
                    continue
                self.fruit_start(fc, report)
            after = [n for n in left if n != name]
            if queue:  # the next fruit, planned while this one moves: this one gone from the plant
                seed = len(self.order) - len(queue) + 1
                pending = self._submit(fc.end_rad, queue[0], [n for n in after if n != queue[0]], seed)
            picked = picking.pick(fc, report, pending, queue)
            here = fc.end_rad
            if picked:
                left.remove(name)
                sup.picked_fruits.add(name)
                if picking.picked_at_once:  # chained: picked once its open is done
                    report.outcome = "picked"
                    self.record("fruit_picked", fruit=name, measured_s=report.measured_s, computed_s=report.computed_s)
            elif pending is not None:  # the missed fruit is still there: the next plan must see it
                pending = None
        picking.finish()

    def fruit_start(self, fc: FruitCycle, report: FruitReport) -> None:
        report.outcome = "picking"
        report.computed_s = fc.time_s
        self.record("fruit_start", fruit=fc.fruit, computed_s=fc.time_s, planning_s=fc.planning_time_s)

    def stored(self, step):
        """The step's plan stored for execution: the early transfer's as it was (it runs)."""
        if self._early is not None and step.plan is self._early.plan:
            return self._early.stored
        return self.sup.store_plan(step.plan, self.sup.scene_key, f"{step.fruit} {step.kind}")

    def is_early(self, stored) -> bool:
        """Whether `stored` is the early transfer (executing since _plan_while_moving)."""
        return self._early is not None and stored is self._early.stored

    def waiting(self, wait, on_wait=None):
        """wait(timeout) until it answers, looking at `on_wait` (the next fruit's plan) between."""
        deadline = time.monotonic() + self.settings.motion_timeout_s
        while True:
            self.check()
            if on_wait is not None:
                on_wait()
            try:
                return wait(self._WAIT_SLICE_S)
            except RequestError as exc:
                if exc.code != "timeout" or time.monotonic() > deadline:
                    raise
            if self.sup.paused is not None or self.sup.pausing is not None:  # a pause stops the clock
                deadline = time.monotonic() + self.settings.motion_timeout_s

    def unpaused(self, call):
        """call() once no pause holds the cycle between its steps (daemon/runtime/pause.py)."""
        return pause.when_unpaused(self.sup, lambda: bool(self._cancel), self.check, call)

    def note_motion(self, step, stored, report: FruitReport, result) -> None:
        """A motion's result into the fruit's report (None: a zero-length step, nothing ran); the
        early transfer's with the time the arm then waited for the rest of the plan."""
        if self.is_early(stored):
            report.exposed_planning_s += self._early.idle_s(result)
            self._early = None
        report.steps.append(
            {
                "step": step.kind,
                "plan_id": stored.plan_id,
                "computed_s": step.plan.trajectory.motion_time_s,
                "measured_s": None if result is None else result.measured_s,
                "settled_s": None if result is None else result.settled_s,
                "start_latency_s": None if result is None else result.start_latency_s,
                # where the arm stops (its via points and its end), each planned at the profile's settle
                "stops": len(step.plan.trajectory.segments),
                "planned_stop_s": step.plan.trajectory.settle_s,
            }
        )
        if result is not None:
            if result.outcome != "done":
                raise RequestError(
                    "fault", f"{step.fruit} {step.kind}: the motion ended {result.outcome} ({result.fault})"
                )
            traj = step.plan.trajectory
            # The motion to its arrival, then its stop until at rest (computed: the profile's settle).
            # Program mode stamps only start and arrival on the controller: the stop is in the wall clock.
            settled = result.settled_s is not None
            measured = (result.measured_s or traj.motion_time_s) + (result.settled_s if settled else 0.0)
            computed = traj.motion_time_s + (traj.settle_s if settled else 0.0)
            report.measured_s += measured
            report.motions_measured_s += measured
            report.motions_computed_s += computed
            report.computed_s += computed - step.duration_s  # the plan counted the settle
            report.exposed_upload_s += result.start_latency_s or 0.0

    def gripper(self, action: str, report: FruitReport, computed_s: float) -> str:
        deadline = time.monotonic() + self.settings.rest_wait_s
        while True:
            try:
                result = self.unpaused(lambda: self.sup.grip(action, self.settings.gripper_timeout_s))
                break
            except RequestError as exc:
                # A run ends at rest, but the velocity estimate dithers by a count: the tick may
                # judge the next tick "not at rest" for a moment. Only that is waited out.
                if exc.refusal is not Refusal.NOT_AT_REST or time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
        return self.note_grip(report, action, result, computed_s)

    def note_grip(self, report: FruitReport, action: str, result: dict, computed_s: float) -> str:
        """A gripper action's result into the fruit's report; a fault or a timeout ends the cycle."""
        outcome, duration = result.get("outcome"), float(result.get("duration_s") or 0.0)
        report.steps.append({"step": action, "outcome": outcome, "duration_s": duration, "computed_s": computed_s})
        report.measured_s += duration
        report.gripper_s += duration
        if outcome in ("fault", "timeout"):
            raise RequestError("fault", f"{report.fruit}: the gripper's {action} ended in {outcome}")
        return outcome

    def grasp(self, report: FruitReport) -> bool:
        for attempt in range(1, self.settings.grasp_attempts + 1):
            report.attempts = attempt
            outcome = self.gripper("close", report, self.settings.cycle.close_time_s)
            if outcome == "holding":
                return True
            self.record("grasp_missed", fruit=report.fruit, attempt=attempt)
            self.gripper("open", report, self.settings.cycle.open_time_s)
        return False
