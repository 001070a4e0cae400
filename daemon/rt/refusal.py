"""One answer to "may this command start now?": the tick's refusal, as a code and a reason."""

from __future__ import annotations

from typing import TYPE_CHECKING

from daemon.rt.outcomes import Refusal, Refused
from hal import COMPLETES, Lifecycle

if TYPE_CHECKING:
    from daemon.rt.controller import RtController


def refusal(
    ctrl: RtController, *, queued: bool = False, grip_action: str | None = None, table_period_s: float | None = None
) -> Refused | None:
    """Why a motion (`table_period_s`: its setpoint table's) or a gripper action (`grip_action`)
    cannot start now, or None. `queued`: it goes behind the steps running on the controller's
    queue, which only a live, unfaulted queue with nothing stopping takes."""
    if queued:
        return _queue_refusal(ctrl)
    hal = ctrl.hal
    if grip_action is not None:
        if hal.end_effector is None:
            return Refused(Refusal.NO_GRIPPER, f"the {hal.backend} backend has no gripper")
        if grip_action not in COMPLETES:
            return Refused(Refusal.UNKNOWN_ACTION, f"unknown gripper action {grip_action!r} (open, close)")
    if ctrl.fault_reason:
        return Refused(Refusal.IN_FAULT, f"in FAULT ({ctrl.fault_reason})")
    if ctrl.run is not None:
        return Refused(Refusal.MOTION_RUNNING, f"motion {ctrl.run.plan_id} is running")
    if grip_action is None and ctrl.recovering:
        return Refused(Refusal.RECOVERING, "the hardware is recovering")
    if ctrl.grip is not None:
        return Refused(Refusal.GRIPPER_BUSY, f"the gripper is busy ({ctrl.grip.action})")
    if ctrl.steps:
        return Refused(Refusal.STEPS_QUEUED, f"{len(ctrl.steps)} step(s) are queued")
    if grip_action is None:
        period_s = ctrl.settings.period_s
        if hal.trajectory_queue is None and table_period_s is not None and abs(table_period_s - period_s) > 1e-12:
            return Refused(
                Refusal.TABLE_PERIOD,
                f"its setpoint table has a row every {table_period_s * 1000:g} ms, the loop ticks "
                f"every {period_s * 1000:g} ms",
            )
        return None
    if hal.lifecycle != Lifecycle.ACTIVE:
        return Refused(Refusal.HARDWARE_STATE, f"the hardware is {hal.lifecycle.value}")
    if not ctrl.at_rest:
        return Refused(Refusal.NOT_AT_REST, "the arm is not at rest")
    return None


def _queue_refusal(ctrl: RtController) -> Refused | None:
    hal = ctrl.hal
    if hal.trajectory_queue is None:
        return Refused(Refusal.NO_QUEUE, f"the {hal.backend} backend's controller does not queue steps")
    if ctrl.fault_reason:
        return Refused(Refusal.IN_FAULT, f"in FAULT ({ctrl.fault_reason})")
    run = ctrl.run
    if run is not None and (run.stop_requested or run.fault is not None):
        return Refused(Refusal.MOTION_STOPPING, f"motion {run.plan_id} is stopping")
    if hal.lifecycle != Lifecycle.ACTIVE:
        return Refused(Refusal.HARDWARE_STATE, f"the hardware is {hal.lifecycle.value}")
    return None
