"""The gripper (the HAL's end effector), as the tick runs it: a Grip command starts only with the
arm at rest and no motion running (or, queued, behind the steps on the controller's queue); the
tick then reads the gripper every tick until the action completes (closed holding or empty,
open), faults, or overruns `gripper_timeout_s` (both protective stops). A held object that is
lost (holding -> empty) is reported, not a fault."""

from __future__ import annotations

from typing import TYPE_CHECKING

from daemon.rt import messages as m
from daemon.rt.outcomes import GripOutcome, Refusal, Refused, answer_fields
from daemon.rt.refusal import refusal
from daemon.rt.steps import RtGrip
from hal import COMPLETES, GripperState, HardwareError

if TYPE_CHECKING:
    from daemon.rt.controller import RtController


class GripperWatch:
    def __init__(self, ctrl: RtController):
        self._ctrl = ctrl
        self.state: GripperState | None = None  # as last read

    def start(self, cmd: m.Grip, now_ns: int) -> None:
        ctrl = self._ctrl
        ee = ctrl.hal.end_effector
        if cmd.queued and ctrl.busy and ee is not None and cmd.action in COMPLETES:
            refused = refusal(ctrl, queued=True) or ctrl.steps.queue_grip(cmd, now_ns)
            self._answer(cmd, refused, queued=True)
            return
        refused = refusal(ctrl, grip_action=cmd.action)
        if refused is None:
            try:
                ee.open() if cmd.action == "open" else ee.close()
            except HardwareError as exc:
                ctrl.fault(f"gripper: {exc}", hardware=True)
                refused = Refused(Refusal.HARDWARE, f"gripper: {exc}")
        if refused is None:
            ctrl.grip = RtGrip(cmd.request_id, cmd.action, now_ns, now_ns + int(ctrl.settings.gripper_timeout_s * 1e9))
        self._answer(cmd, refused)

    def _answer(self, cmd: m.Grip, refused, queued: bool = False) -> None:
        fields = {"queued": True} if queued else {}
        self._ctrl.event(
            "grip",
            request_id=cmd.request_id,
            action=cmd.action,
            accepted=refused is None,
            **answer_fields(refused),
            **fields,
        )

    def watch(self, now_ns: int) -> None:
        """Every tick while there is a gripper: its state, the running action's end or timeout."""
        ctrl = self._ctrl
        ee = ctrl.hal.end_effector
        state = ee.read()
        before = self.state
        grip = ctrl.grip
        if state is before and grip is None and state is not GripperState.FAULT:
            return  # the idle tick's case: nothing changed, nothing running, no fault to latch
        self.state = state
        if state != before:
            ctrl.event("gripper", state=state.value)
        if state == GripperState.FAULT and not ctrl.fault_reason:
            ctrl.fault(f"gripper: fault ({ee.fault_reason or 'reported by the gripper'})", hardware=True)
        if before == GripperState.HOLDING and state == GripperState.EMPTY and grip is None:
            ctrl.event("gripper_lost_object", level="warning")
        if grip is None:
            return
        done = state in COMPLETES[grip.action]
        grip.apart = grip.apart or not done
        if done and grip.queued and not grip.apart:
            # The controller's own movement, not a state from before it began: its stamps show it
            # (a noisy line may lose every frame that carried them; the state seen apart from the
            # goal since the grip began shows it too), or the gripper's own stamp of its change
            # into this goal state after the grip began (the movement's start, its frames lost,
            # stamped before the step it follows ended: issue #30's campaign, seed 7).
            moved = ee.moved_ns is not None and ee.moved_ns >= grip.start_ns and (ee.changed_ns or 0) >= ee.moved_ns
            done = moved or (ee.changed_ns is not None and ee.changed_ns >= grip.start_ns)
        if done or state == GripperState.FAULT or now_ns > grip.deadline_ns:
            self._end(grip, state, done, now_ns)

    def _end(self, grip: RtGrip, state: GripperState, done: bool, now_ns: int) -> None:
        ctrl = self._ctrl
        ee = ctrl.hal.end_effector
        ctrl.grip = None
        if done:
            outcome = GripOutcome(state.value)
        else:
            outcome = GripOutcome.FAULT if state == GripperState.FAULT else GripOutcome.TIMEOUT
        # The gripper's own time where the backend stamps it (a slow link reports late), else the tick's.
        t0 = ee.moved_ns if ee.moved_ns is not None and ee.moved_ns >= grip.start_ns else grip.start_ns
        t1 = ee.changed_ns if done and ee.changed_ns is not None and ee.changed_ns >= t0 else now_ns
        if outcome is GripOutcome.TIMEOUT:
            ctrl.fault(
                f"gripper: did not {grip.action} within {ctrl.settings.gripper_timeout_s:.2f} s (it is {state.value})",
                hardware=True,
            )
        ctrl.event(
            "grip_end",
            request_id=grip.request_id,
            action=grip.action,
            outcome=outcome,
            duration_s=(t1 - t0) * 1e-9,
            reported_after_s=(now_ns - grip.start_ns) * 1e-9,
            queued=grip.queued,
        )
        ctrl.steps.end_ns = t1
        if grip.queued and grip.action == "close" and outcome is GripOutcome.EMPTY and ctrl.steps:
            # The controller halted its queue: nothing was grasped, nothing after it runs.
            ctrl.steps.drop("the close ended empty: the controller halted its queue")
            try:
                ctrl.hal.trajectory_queue.drop_queued()
            except HardwareError as exc:
                ctrl.event("drop_not_taken", level="warning", error=str(exc))
        ctrl.steps.promote(now_ns)
