"""The pick cycle's steps one after the other, each awaited (any backend): the fruit's motions
through `execute`, its gripper actions through `grip`; on a program-mode controller (not chained)
every motion to come is staged while this one runs, the next fruit's first too once its plan is
ready."""

from __future__ import annotations

import time
from concurrent.futures import Future
from typing import TYPE_CHECKING

from daemon.core.cycle import FruitCycle
from daemon.runtime.state import RequestError

if TYPE_CHECKING:
    from daemon.runtime.cycle import CycleRunner
    from daemon.runtime.cycle_report import FruitReport


class StepByStep:
    queues = False  # the motions go one by one, each started by the host
    picked_at_once = True  # a fruit is picked when its steps return

    def __init__(self, runner: CycleRunner):
        self._runner = runner
        self._prestored = None  # the next fruit's first motion, stored (and staged) ahead

    def take_ahead(self, name: str) -> FruitCycle | None:
        return None  # nothing is planned ahead onto a controller

    def pick(self, fc: FruitCycle, report: FruitReport, pending: Future | None, queue: list[str]) -> bool:
        return self._pick(fc, report, self._first_of(pending))

    def finish(self) -> None:
        pass

    def steps_left(self) -> bool:
        return False

    def _first_of(self, pending: Future | None):
        """The next fruit's first motion, stored for execution, if its plan is ready by then."""
        r = self._runner

        def first():
            if self._prestored is not None:
                return self._prestored  # stored (and staged) already
            if pending is None or not pending.done() or pending.exception() is not None:
                return None
            fc = pending.result()
            plan = next(s.plan for s in fc.steps if s.plan is not None)
            self._prestored = r.sup.store_plan(plan, r.sup.scene_key, f"{fc.fruit} {fc.steps[0].kind}")
            return self._prestored

        return first

    def _pick(self, fc: FruitCycle, report: FruitReport, next_first=None) -> bool:
        """Run one fruit's steps; False when the grasp missed every attempt (skipped).
        `next_first()`: the next fruit's first motion, stored, once its plan is ready (staged
        during this fruit's last motion)."""
        r = self._runner
        sup = r.sup
        pre, self._prestored = self._prestored, None
        stored = {
            i: pre
            if pre is not None and pre.plan is step.plan  # staged during the last fruit's last motion
            else r.stored(step)
            for i, step in enumerate(fc.steps)
            if step.plan is not None
        }
        moving = sorted(stored)
        staged = {pre.plan_id} if pre is not None and any(v is pre for v in stored.values()) else set()
        missed = False
        t_start = time.monotonic()
        for i, step in enumerate(fc.steps):
            r.check()
            r.current = (fc.fruit, step.kind)
            if step.kind == "close":
                missed = not r.grasp(report)
                if missed:
                    report.outcome = "skipped"
                    report.reason = f"missed {r.settings.grasp_attempts} time(s): the gripper closed empty"
                    r.record("fruit_skipped", fruit=fc.fruit, reason=report.reason)
            elif step.kind == "open":
                if not missed:  # after a miss the gripper is open already
                    if sup.gripper_state == "empty":  # it slipped out on the way (the tick reported it)
                        missed = True
                        report.outcome = "skipped"
                        report.reason = "lost on the way to the drop: the gripper was empty there"
                        r.record("fruit_lost", fruit=fc.fruit)
                    r.gripper("open", report, step.duration_s)
            else:
                # Program mode: every motion to come goes up while this one runs, in the order they
                # will run, the next fruit's first too once its plan is ready (the line at 9600
                # baud needs about a motion's time for its points: it must not idle).
                ahead = [stored[k] for k in moving if k > i]
                first_next = next_first() if next_first is not None else None
                ahead += [first_next] if first_next is not None else []
                nxt = [a for a in ahead if a.plan_id not in staged]
                staged.update(a.plan_id for a in nxt)
                staged.add(stored[i].plan_id)
                self._motion(step, stored[i], report, nxt)
            report.wall_s = time.monotonic() - t_start
        return not missed

    def _motion(self, step, stored, report: FruitReport, ahead: list) -> None:
        """Execute one motion (the early transfer runs already) and wait for its end; the
        motions `ahead` (program mode) are staged meanwhile, in order."""
        r = self._runner
        sup = r.sup
        result = None
        try:
            if not r.is_early(stored):
                r.unpaused(lambda: sup.execute(stored.plan_id))
            for nxt in ahead:
                sup.stage(nxt)
            result = sup.wait_result(stored.plan_id, r.settings.motion_timeout_s)
        except RequestError as exc:
            if exc.code != "nothing_to_do":  # a zero-length step (the arm is there already)
                raise
        r.note_motion(step, stored, report, result)
