"""The pick cycle on a controller that queues steps (program mode on the MK2, `Hardware.trajectory_queue`):
every step of a fruit goes onto the controller's queue at once, and the next fruit's too as soon
as its plan is ready and this fruit is grasped, so the controller runs transfer, approach,
close, detach, retreat, to-drop, open and the next transfer back to back, with no word from the
host between them (docs/mk2-protocol.md, "Chaining").

The host follows: it takes each step's result in order, as the tick reports it (a poll late,
which no longer holds anything up). What the arm waited for is what the controller stamps: the
time it held a queued motion ready and idle because its points were not up yet
(`exposed_upload_s`).

A queued close that ends empty halts the controller's queue (nothing after it runs; the tick
reports those steps "dropped"). The cycle opens, closes again (the arm is at rest at the grasp:
no queue then), and on a grasp queues the rest of the fruit again; missed every attempt, it
queues the way out (detach, retreat, to-drop) without the open. A fruit's open is left running
when its steps are collected: the next fruit's steps go behind it, and it is collected after them
(`_finish_tail`), when the fruit counts as picked.
"""

from __future__ import annotations

import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from daemon.core.cycle import FruitCycle
from daemon.rt.outcomes import Refusal
from daemon.runtime.runs import StoredPlan
from daemon.runtime.state import RequestError

if TYPE_CHECKING:
    from daemon.runtime.cycle import CycleRunner
    from daemon.runtime.cycle_report import FruitReport


@dataclass
class QueuedStep:
    index: int  # in FruitCycle.steps
    kind: str
    handle: StoredPlan | int  # a motion's stored plan, a grip's request id


@dataclass
class QueuedFruit:
    fc: FruitCycle
    report: FruitReport
    stored: dict[int, StoredPlan]  # a motion step's index -> its plan, stored for execution
    t_start_s: float
    steps: list[QueuedStep] = field(default_factory=list)
    missed: bool = False


class Chained:
    """All of a fruit's steps on the controller's queue at once, the next fruit's behind them as
    soon as its plan is ready and this fruit is grasped; the results taken in order."""

    queues = True
    picked_at_once = False  # picked once its open is done (collected behind the next fruit)

    def __init__(self, runner: CycleRunner):
        self._runner = runner
        self._tail: tuple[QueuedFruit, QueuedStep] | None = None  # the last fruit's open, still running
        self._ahead: QueuedFruit | None = None  # the next fruit, queued on the controller already
        self._taken: QueuedFruit | None = None  # the one take_ahead returned

    def take_ahead(self, name: str) -> FruitCycle | None:
        ahead, self._ahead = self._ahead, None
        self._taken = ahead if ahead is not None and ahead.fc.fruit == name else None
        return None if self._taken is None else self._taken.fc

    def pick(self, fc: FruitCycle, report: FruitReport, pending: Future | None, queue: list[str]) -> bool:
        taken, self._taken = self._taken, None
        fruit = taken if taken is not None and taken.fc is fc else self._queue_fruit(fc, report)
        self._finish_tail()  # the last fruit's open: this fruit's steps are queued behind it
        return self._pick_queued(fruit, self._next_when_planned(pending, queue))

    def finish(self) -> None:
        self._finish_tail()

    def steps_left(self) -> bool:
        return bool(self._tail or self._ahead)

    def _queue_fruit(self, fc, report) -> QueuedFruit:
        r = self._runner
        stored = {i: r.stored(step) for i, step in enumerate(fc.steps) if step.plan is not None}
        fruit = QueuedFruit(fc, report, stored, time.monotonic())
        first = 0
        if r.is_early(stored.get(0)):  # on the controller's queue already
            fruit.steps.append(QueuedStep(0, fc.steps[0].kind, stored[0]))
            first = 1
        self._queue_steps(fruit, range(first, len(fc.steps)))
        return fruit

    def _queue_steps(self, fruit: QueuedFruit, indices, again: bool = False) -> None:
        """Each step behind the ones queued (the first of all starts at once: nothing runs).
        `again` (after a missed grasp): each motion under a new plan id, its own result apart
        from the dropped one."""
        r = self._runner
        sup = r.sup
        for i in indices:
            step = fruit.fc.steps[i]
            if step.kind in ("close", "open"):
                fruit.steps.append(QueuedStep(i, step.kind, sup.grip_request(step.kind, queued=True)))
                continue
            if again:
                fruit.stored[i] = sup.store_plan(step.plan, sup.scene_key, f"{step.fruit} {step.kind}")
            try:
                sup.execute(fruit.stored[i].plan_id, queued=True)
            except RequestError as exc:
                if exc.code != "nothing_to_do":  # a zero-length step (the arm is there already)
                    raise
                r.note_motion(step, fruit.stored[i], fruit.report, None)
                continue
            fruit.steps.append(QueuedStep(i, step.kind, fruit.stored[i]))

    def _result_of(self, q: QueuedStep, on_wait=None):
        r = self._runner
        sup = r.sup
        if q.kind in ("close", "open"):
            return r.waiting(lambda t: sup.wait_grip(q.handle, q.kind, t), on_wait)
        return r.waiting(lambda t: sup.wait_result(q.handle.plan_id, t), on_wait)

    def _pick_queued(self, fruit: QueuedFruit, queue_next) -> bool:
        """Follow one queued fruit's steps to its open (left running: the tail); False when the
        grasp missed every attempt. `queue_next()`: queue the next fruit if its plan is ready
        (called while this fruit's steps after its grasp run)."""
        r = self._runner
        sup = r.sup
        report, steps = fruit.report, fruit.fc.steps
        grasped = False
        k = 0
        while k < len(fruit.steps):
            q = fruit.steps[k]
            step = steps[q.index]
            r.current = (fruit.fc.fruit, step.kind)
            if q.kind == "open" and k == len(fruit.steps) - 1:
                self._tail = (fruit, q)  # collected behind the next fruit's steps
                return not fruit.missed
            on_wait = queue_next if grasped else None
            result = self._result_of(q, on_wait)
            if q.kind == "close":
                report.attempts = 1
                outcome = r.note_grip(report, "close", result, r.settings.cycle.close_time_s)
                if outcome != "holding":
                    self._regrasp(fruit, k)
                grasped = not fruit.missed
            elif q.kind == "open":
                r.note_grip(report, "open", result, r.settings.cycle.open_time_s)
            else:
                r.note_motion(step, q.handle, report, result)
                if step.kind.endswith("to-drop") and grasped and sup.gripper_state == "empty":
                    fruit.missed = True  # it slipped out on the way (the tick reported it)
                    report.outcome = "skipped"
                    report.reason = "lost on the way to the drop: the gripper was empty there"
                    r.record("fruit_lost", fruit=fruit.fc.fruit)
            report.wall_s = time.monotonic() - fruit.t_start_s
            k += 1
        return not fruit.missed

    def _regrasp(self, fruit: QueuedFruit, k: int) -> None:
        """The queued close ended empty: the controller dropped what followed it. Open, close
        again (at rest: no queue) up to grasp_attempts in all, then queue the rest again."""
        r = self._runner
        report, name = fruit.report, fruit.fc.fruit
        for q in fruit.steps[k + 1 :]:  # their "dropped" ends, so none is left waiting
            result = self._result_of(q)
            outcome = result.get("outcome") if isinstance(result, dict) else result.outcome
            if outcome != "dropped":
                raise RequestError("fault", f"{name} {q.kind}: expected dropped after the missed grasp, got {outcome}")
        del fruit.steps[k + 1 :]
        r.record("grasp_missed", fruit=name, attempt=1)
        r.gripper("open", report, r.settings.cycle.open_time_s)
        held = False
        for attempt in range(2, r.settings.grasp_attempts + 1):
            report.attempts = attempt
            if r.gripper("close", report, r.settings.cycle.close_time_s) == "holding":
                held = True
                break
            r.record("grasp_missed", fruit=name, attempt=attempt)
            r.gripper("open", report, r.settings.cycle.open_time_s)
        later = range(fruit.steps[k].index + 1, len(fruit.fc.steps))
        if not held:
            fruit.missed = True
            report.outcome = "skipped"
            report.reason = f"missed {r.settings.grasp_attempts} time(s): the gripper closed empty"
            r.record("fruit_skipped", fruit=name, reason=report.reason)
            later = [i for i in later if fruit.fc.steps[i].kind != "open"]  # open already
        self._queue_steps(fruit, later, again=True)

    def _finish_tail(self) -> None:
        """The last fruit's open, left running: its result, and the fruit picked."""
        r = self._runner
        tail, self._tail = self._tail, None
        if tail is None:
            return
        fruit, q = tail
        r.current = (fruit.fc.fruit, "open")
        r.note_grip(fruit.report, "open", self._result_of(q), r.settings.cycle.open_time_s)
        fruit.report.wall_s = time.monotonic() - fruit.t_start_s
        if not fruit.missed:
            fruit.report.outcome = "picked"
            r.record(
                "fruit_picked",
                fruit=fruit.fc.fruit,
                measured_s=fruit.report.measured_s,
                computed_s=fruit.report.computed_s,
            )

    def _next_when_planned(self, pending: Future | None, queue: list[str]):
        """Chained: queue the next fruit's steps as soon as its plan is ready (called while this
        fruit's steps after its grasp run), so the controller goes on to it with no pause."""
        r = self._runner

        def queue_next() -> None:
            if self._ahead is not None or pending is None or not queue or not pending.done():
                return
            if pending.exception() is not None:
                return  # the loop reports it when it gets there
            fc = pending.result()
            if fc.fruit != queue[0]:
                return
            report = r.reports[fc.fruit]
            r.fruit_start(fc, report)
            try:
                self._ahead = self._queue_fruit(fc, report)
            except RequestError as exc:
                if exc.refusal is not Refusal.MOTION_STOPPING:
                    raise
                # A stop came while this fruit went onto the controller's queue (flowing, that is
                # as this fruit's way out begins): what of it went is dropped with the rest, and
                # this fruit's own stopped motion ends the cycle.
                r.record("fruit_not_queued", fruit=fc.fruit, reason=str(exc))

        return queue_next
