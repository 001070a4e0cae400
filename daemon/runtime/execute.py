"""Starting a motion: a stored plan checked against the state, the scene and where the arm is,
its record opened, and the tick asked to run it (now, or queued behind the steps on a controller
that queues them); a run the tick does not start leaves no result, its record says why."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from daemon.rt import messages as m
from daemon.runtime.plans import check_start
from daemon.runtime.runs import MotionRun, StoredPlan, open_record
from daemon.runtime.state import RequestError, State

if TYPE_CHECKING:
    from daemon.runtime.supervisor import Supervisor


def execute_stored(
    sup: Supervisor, stored: StoredPlan, wait_s: float = 2.0, queued: bool = False, resuming=None
) -> StoredPlan:
    """execute's work on a plan at hand; `resuming` (pause.Paused): the rest of that paused
    motion, the one execute PAUSED takes."""
    plan_id = stored.plan_id
    with sup._lock:
        if sup.state == State.PAUSED and (resuming is None or sup.paused is not resuming):
            raise RequestError("paused", f"execute refused: PAUSED ({sup.paused.plan_id}); resume or stop first")
        behind = None
        if queued and (sup.run is not None or sup.queued_runs):
            behind = sup.queued_runs[-1] if sup.queued_runs else sup.run
        if behind is not None and sup.state == State.FAULT:
            raise RequestError("fault", f"execute refused: in FAULT ({sup.fault_reason}); reset first")
        paused_here = resuming is not None and sup.state == State.PAUSED
        if behind is None and not paused_here and (sup.state != State.IDLE or sup.run is not None):
            raise RequestError(
                "busy" if sup.state != State.FAULT else "fault",
                f"execute refused: the supervisor is {sup.state.value}"
                + (f" ({sup.fault_reason}); reset first" if sup.state == State.FAULT else ""),
            )
        here = sup.hold_rad if behind is None else behind.plan.plan.waypoints_rad[-1]
        check_start(stored, sup.scene_key, here, sup.settings.start_tolerance_deg)
        run_id = sup._next_run
        sup._next_run += 1
        recorder = open_record(
            stored, sup.settings.record_dir, sup.profile, sup.scene, sup.settings.rate_hz, sup.now_ns
        )
        run = MotionRun(stored, run_id, recorder, sup.now_ns(), resumed=resuming)
        if resuming is not None:
            sup.paused = None
            sup.record_event(
                "resume", record_of=run, plan_id=plan_id, computed_s=round(stored.plan.trajectory.motion_time_s, 4)
            )
        if behind is None:
            sup.run = run
        else:
            sup.queued_runs.append(run)
    try:
        reply = sup.requests.ask(
            lambda rid: m.Execute(rid, run_id, plan_id, stored.plan.trajectory, stored.table, behind is not None),
            wait_s,
            "accept the motion",
        )
    except RequestError:
        drop_run(sup, run_id, "not accepted", resuming)
        raise
    if not reply.get("started"):
        drop_run(sup, run_id, reply.get("reason") or "refused", resuming)
        raise RequestError(
            "busy", f"execute refused: {reply.get('reason') or 'another motion started first'}", reply.get("code")
        )
    return stored


def drop_run(sup: Supervisor, run_id: int, reason: str, resuming=None) -> None:
    """A run the tick did not start: no result, its record finished with the reason (a paused
    motion's rest: PAUSED again)."""
    with sup._lock:
        if resuming is not None and sup.paused is None and sup.state == State.PAUSED:
            sup.paused = resuming
        run = sup.run
        queued = sup._queued_run(run_id)
        if queued is not None:
            run = queued
            sup.queued_runs.remove(run)
        elif run is None or run.run_id != run_id:
            return
        else:
            sup.run = None
    if run.recorder is not None:
        run.recorder.event(time.monotonic_ns(), "not_started", "warning", reason=reason)
        run.recorder.close()
