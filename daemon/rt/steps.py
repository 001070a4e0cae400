"""The steps the tick runs: a motion (RtRun) or a gripper action (RtGrip), and, on a controller
that queues them (`Hardware.trajectory_queue`), the steps queued behind the current one.

An Execute or a Grip marked `queued` that comes while a step runs goes to the controller at once,
behind the steps before it, and waits here; the controller starts it the moment the step before
it is done, with no word from the host between them (no line latency, no upload, in the cycle).
The tick follows the steps in their order: when one ends, the next is current (its start and
arrival are the controller's stamps). A fault or a stop drops them (the controller's abort drops
its queue too); a queued close that ends empty drops them (the controller halts its queue:
nothing was grasped), each reported `dropped`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from daemon.rt import messages as m
from daemon.rt.executor import Executor, ProgramExecutor
from daemon.rt.outcomes import GripOutcome, Refusal, Refused, RunOutcome
from hal import HardwareError, LimitViolation

if TYPE_CHECKING:
    from daemon.rt.controller import RtController


@dataclass
class RtGrip:
    request_id: int
    action: str
    start_ns: int
    deadline_ns: int
    queued: bool = False  # on the controller's queue: it starts there when the step before it is done
    # A state outside the action's goal read since it became current: the gripper moved after it
    # began (its goal read later is its own doing, stamped or not; daemon/rt/gripper_watch.py).
    apart: bool = False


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


def goal_counts(profile, trajectory) -> np.ndarray:
    return np.round(trajectory.waypoints_rad[-1] / profile.rad_per_count).astype(np.int64)


class StepQueue:
    """The steps on the controller's queue after the current one, in the controller's order."""

    def __init__(self, ctrl: RtController):
        self._ctrl = ctrl
        self._items: deque[RtRun | RtGrip] = deque()
        self.end_ns = 0  # when the last step ended (a queued grip's movement starts after it)

    def __len__(self) -> int:
        return len(self._items)

    def queue_run(self, cmd: m.Execute, now_ns: int) -> Refused | None:
        """A motion behind the current steps: to the controller's queue now, current here later;
        the refusal when the HAL refused it (a fault then)."""
        ctrl = self._ctrl
        traj = cmd.trajectory
        ex = ProgramExecutor(traj, ctrl.settings.settle_timeout_s)
        run = RtRun(cmd.run_id, cmd.plan_id, ex, goal_counts(ctrl.profile, traj), now_ns, queued=True)
        try:
            ctrl.hal.trajectory_queue.queue(traj, math.radians(ctrl.settings.arrival_tolerance_deg), key=cmd.plan_id)
        except LimitViolation as exc:
            ctrl.fault(f"limit: {exc}")
            return Refused(Refusal.HARDWARE, f"limit: {exc}")
        except HardwareError as exc:
            ctrl.fault(f"hardware: {exc}", hardware=True)
            return Refused(Refusal.HARDWARE, f"hardware: {exc}")
        self._items.append(run)
        ctrl.event("run_queued", run_id=cmd.run_id, plan_id=cmd.plan_id, behind=len(self._items))
        return None

    def queue_grip(self, cmd: m.Grip, now_ns: int) -> Refused | None:
        try:
            self._ctrl.hal.end_effector.queue(cmd.action == "close")
        except HardwareError as exc:
            return Refused(Refusal.HARDWARE, f"gripper: {exc}")
        self._items.append(RtGrip(cmd.request_id, cmd.action, now_ns, now_ns, queued=True))
        return None

    def promote(self, now_ns: int) -> None:
        """The current step is over: the next queued one is current (the controller runs it already,
        or starts it the moment the line has it)."""
        ctrl = self._ctrl
        if ctrl.run is not None or ctrl.grip is not None or not self._items or ctrl.fault_reason:
            return
        item = self._items.popleft()
        if isinstance(item, RtGrip):
            item.start_ns = min(self.end_ns or now_ns, now_ns)
            item.deadline_ns = now_ns + int(ctrl.settings.gripper_timeout_s * 1e9)
            ctrl.grip = item
            ctrl.event("grip_started", request_id=item.request_id, action=item.action)
            return
        item.executor.start(now_ns * 1e-9)
        item.start_ns = now_ns
        ctrl.run = item
        try:
            ctrl.hal.trajectory_queue.follow(item.plan_id)
        except HardwareError as exc:
            ctrl.fault(f"hardware: {exc}", hardware=True)
        ctrl.event("run_started", run_id=item.run_id, plan_id=item.plan_id, start_ns=now_ns, queued=True)

    def drop(self, reason: str) -> None:
        """The queued steps will not run (a fault, a stop, a close that ended empty): each ends
        `dropped`, with the reason."""
        while self._items:
            item = self._items.popleft()
            if isinstance(item, RtGrip):
                self._ctrl.event(
                    "grip_end",
                    request_id=item.request_id,
                    action=item.action,
                    outcome=GripOutcome.DROPPED,
                    duration_s=0.0,
                    reported_after_s=0.0,
                    reason=reason,
                    queued=True,
                )
            else:
                self._ctrl.event(
                    "run_end",
                    run_id=item.run_id,
                    plan_id=item.plan_id,
                    outcome=RunOutcome.DROPPED,
                    measured_s=None,
                    final_error_counts=[],
                    fault=reason,
                    start_ns=None,
                    arrival_ns=None,
                    end_ns=None,
                )
