"""Pause and resume (issue #32): the operator's hand on a running motion.

`pause` stops the motion on its path: the tick's stop (the executor's deceleration along the
line or curve, and on a drive that holds the future its own brake along the rows it holds,
`JointCommand.halt`), with nothing cancelled. Once the arm is at rest the supervisor is PAUSED:
the motion has not ended (no result yet: `pickctl execute` and a pick cycle go on waiting), its
rest is kept, and the arm is held where it stopped. `resume` times the rest of the same path from
there in minimum time (daemon.core.retime, at the speed override of the moment) and runs it; its
result is the motion's, under the motion's plan id. A pause while a pick cycle is between two
steps (a gripper acting, the next motion being planned) holds the cycle before its next step.

    MOVING --pause--> STOPPING (braking on the path) --at rest--> PAUSED --resume--> MOVING
    PAUSED --stop--> IDLE (the motion's result: stopped)       any --fault--> FAULT

The braking time computed (`braking_s`, in the reply's event and the record): on a drive that
holds the future its brake along the rows from the tick that asked (the drive's own law, stepped
as the drive steps it: mk2spec.row_buffer.brake_time_s); elsewhere the executor's stop (the line's
path deceleration, eq. 23). A program-mode controller stops on its own (its abort along the line)
and the rest goes up as a new program.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from daemon.core.line_validator import MotionValidator
from daemon.core.monitor import curves_ahead, first_blocked
from daemon.core.retime import Bounds, PathPoint, locate, point_rad, resume_trajectory
from daemon.rt import messages as m
from daemon.rt.table import build_table
from daemon.runtime.runs import MotionResult, StoredPlan
from daemon.runtime.state import RequestError, State
from mk2spec.motion import MotionKind
from mk2spec.row_buffer import brake_time_s

if TYPE_CHECKING:
    from daemon.runtime.runs import MotionRun
    from daemon.runtime.supervisor import Supervisor


@dataclass(frozen=True)
class Pausing:
    """A pause asked for: the run it stops, and what its brake was computed to take."""

    run_id: int
    asked_ns: int
    braking_s: float | None = None
    stop_ns: int | None = None  # the tick the stop began on
    segment: int = 0  # where on the path it began (the table's segment and row; row None: at rest)
    row: int | None = None


@dataclass(frozen=True)
class Paused:
    """A motion paused at rest on its path (or a cycle held between steps: `point` None)."""

    plan_id: str
    label: str
    stored: StoredPlan | None  # what was running (a rest itself, after an earlier pause)
    point: PathPoint | None
    at_rad: np.ndarray | None
    pauses: int
    braking_s: float | None = None
    braked_s: float | None = None  # from the stop's tick to the run's end at rest, measured

    def to_dict(self) -> dict[str, Any]:
        return {
            "plan_id": self.plan_id,
            "between_steps": self.point is None,
            "segment": None if self.point is None else self.point.segment + 1,
            "at_deg": None if self.at_rad is None else [round(math.degrees(v), 4) for v in self.at_rad],
            "braking_computed_s": self.braking_s,
            "braking_measured_s": self.braked_s,
            "pauses": self.pauses,
        }


def pause(sup: Supervisor) -> dict[str, Any]:
    """Ask the tick to stop the motion on its path, to be resumed; refused (RequestError, its
    reason) in FAULT, while idle, stopping or already paused, and with steps queued behind the
    motion on a program-mode controller (a chained cycle: its queue cannot be held, stop it)."""
    with sup._lock:
        state, run, cycle = sup.state, sup.run, sup.cycle
        if state == State.FAULT:
            raise RequestError("fault", f"pause refused: in FAULT ({sup.fault_reason}); reset first")
        if state == State.PAUSED or sup.pausing is not None:
            raise RequestError(
                "busy",
                "pause refused: already paused" if state == State.PAUSED else "pause refused: a pause is under way",
            )
        cycle_running = cycle is not None and not cycle.finished
        if run is None and not cycle_running:
            raise RequestError("busy", f"pause refused: nothing moves (the supervisor is {sup.visible_state.value})")
        if run is not None and (state == State.STOPPING or run.stop_requested or run.fault is not None):
            raise RequestError("busy", f"pause refused: motion {run.plan.plan_id} is stopping")
        if sup.queued_runs:
            raise RequestError(
                "busy",
                f"pause refused: {len(sup.queued_runs)} motion(s) are queued on the controller behind "
                f"{run.plan.plan_id} (a chained cycle in program mode cannot be held); stop it instead",
            )
        if run is None:  # a cycle between steps: held before its next one
            sup.paused = Paused(f"cycle {cycle.cycle_id}", "between steps", None, None, None, 1)
            sup._set_state(State.PAUSED, cycle_id=cycle.cycle_id, between_steps=True)
            return {"state": sup.visible_state.value, "cycle_id": cycle.cycle_id, "between_steps": True}
        sup.pausing = Pausing(run.run_id, sup.now_ns())
    try:
        sup._send(m.Stop())
    except RequestError:
        with sup._lock:
            sup.pausing = None
        raise
    return {"state": "pausing", "plan_id": run.plan.plan_id}


def braking_s(sup: Supervisor, run: MotionRun, segment: int, row: int | None) -> float | None:
    """What the stop from `row` of `segment` was computed to take: the drive's brake along its rows
    where it holds the future, else the executor's along the line (s' / A); None at rest."""
    table = run.plan.table
    if row is None or segment >= len(table.segments):
        return None
    seg = table.segments[segment]
    if row >= seg.rows:
        return None
    period = table.period_s
    if sup.hal_status.get("holds_future") and table.ahead_rows:
        return round(brake_time_s(seg.packed, period, sup.profile.acceleration_max_rad_s2, row), 4)
    if seg.curve is None:
        return float(seg.sd_1_s[row]) / seg.path_acceleration_1_s2 if seg.path_acceleration_1_s2 > 0 else None
    return None  # a curve's stop on a drive without rows: its deceleration is found tick by tick


def on_stopping(sup: Supervisor, run: MotionRun, f: dict, t_ns: int) -> None:
    """The tick began the stop of a run being paused: its braking computed, recorded."""
    if sup.pausing is None or sup.pausing.run_id != run.run_id:
        return
    segment, row = int(f.get("segment") or 0), f.get("row")
    braking = braking_s(sup, run, segment, row)
    sup.pausing = replace(sup.pausing, braking_s=braking, stop_ns=f.get("at_ns"), segment=segment, row=row)
    sup.record_event(
        "pause",
        t_ns=t_ns,
        plan_id=run.plan.plan_id,
        segment=segment,
        row=row,
        braking_s=braking,
        start_ns=run.start_ns,
        at_ns=f.get("at_ns"),
    )


def on_run_end(sup: Supervisor, run: MotionRun, f: dict) -> bool:
    """A run's end while a pause of it was asked for: at rest after the stop, the motion PAUSED
    (True: the run's result is not published, the resumed run's will be); any other end is
    the run's own (False)."""
    pausing = sup.pausing
    if pausing is None or pausing.run_id != run.run_id:
        return False
    sup.pausing = None
    if f["outcome"] != "stopped" or sup.hold_rad is None:
        return False
    traj = run.plan.plan.trajectory
    segment = min(pausing.segment, len(traj.segments) - 1)
    table = run.plan.table.segments[segment]
    within = None
    if table.curve is not None:  # the curve from the stop's row on (the arm does not go back)
        within = (float(table.s[min(pausing.row or 0, table.rows - 1)]) - 1e-6, math.inf)
    point = locate(traj, segment, sup.hold_rad, within)
    braked = None
    if pausing.stop_ns is not None and f.get("end_ns"):
        braked = round((f["end_ns"] - pausing.stop_ns) * 1e-9, 4)
    was = run.resumed
    plan_id, label = (was.plan_id, was.label) if was is not None else (run.plan.plan_id, run.plan.label)
    sup.paused = Paused(
        plan_id,
        label,
        run.plan,
        point,
        sup.hold_rad.copy(),
        1 + (was.pauses if was is not None else 0),
        pausing.braking_s,
        braked,
    )
    off_deg = math.degrees(float(np.max(np.abs(point_rad(traj, point) - sup.hold_rad))))
    sup.record_event("paused", record_of=run, **sup.paused.to_dict(), off_path_deg=round(off_deg, 5))
    sup._set_state(State.PAUSED, plan_id=plan_id)
    return True


def _wait_still(sup: Supervisor, patience_s: float = 1.5) -> None:
    """Until two readings one after the other show the same encoder counts (a program-mode
    controller is polled at a few Hz: the state the run ended on may be from before the last of
    its abort's creep, and the rest must start where the arm is, within the controller's 10
    counts), or `patience_s`."""
    deadline = time.monotonic() + patience_s
    seen = None
    while time.monotonic() < deadline:
        with sup._lock:
            st = sup.last_state
        if st is not None:  # a new reading: the controller's own clock moved (a tick repeats a poll)
            if seen is not None and st.hardware_time_s != seen.hardware_time_s:
                if np.array_equal(st.counts, seen.counts):
                    return
            if seen is None or st.hardware_time_s != seen.hardware_time_s:
                seen = st
        time.sleep(0.02)


def resume(sup: Supervisor) -> dict[str, Any]:
    """The rest of the paused motion from where the arm rests, timed again (at the speed override
    now), certified again where the scene changed meanwhile, and run; or the cycle held between
    steps let go. Refused (RequestError) when not PAUSED."""
    _wait_still(sup)
    with sup._lock:
        p = sup.paused
        if sup.state == State.FAULT:
            raise RequestError("fault", f"resume refused: in FAULT ({sup.fault_reason}); reset first")
        if p is None or sup.state != State.PAUSED:
            raise RequestError(
                "busy", f"resume refused: nothing is paused (the supervisor is {sup.visible_state.value})"
            )
        if p.point is None:
            sup.paused = None
            sup._set_state(State.IDLE, resumed=True)
            sup.unpaused.notify_all()
            return {"state": sup.visible_state.value, "resumed": p.plan_id}
        traj = p.stored.plan.trajectory
        if np.abs(p.at_rad - traj.waypoints_rad[-1]).max() <= math.radians(sup.settings.arrival_tolerance_deg):
            end_paused(sup, "done", None)  # it stopped at its goal: nothing is left to run
            sup._set_state(State.IDLE, resumed=True)
            return {"state": sup.visible_state.value, "resumed": p.plan_id, "at_goal": True}
        bounds = Bounds.of(sup.profile, sup.speed_override)
        scene_key, scene = sup.scene_key, sup.scene
        # the arm as last read (after _wait_still): the hold set at the run's end may be from a
        # reading before the last of its stop (program mode: 16-43 counts before, beside two hogs)
        here = (sup.last_state.position_rad if sup.last_state is not None else sup.hold_rad).copy()
    point = p.point
    if np.abs(here - p.at_rad).max() > 1e-9:  # the arm crept on after the pause's last state
        within = None if traj.kind is not MotionKind.SMOOTH else (point.s - 0.05, math.inf)
        point = locate(traj, point.segment, here, within)
    # from exactly where the arm stands (a program-mode controller's check allows 10 counts)
    rest = resume_trajectory(traj, point, bounds, from_rad=here)
    if p.stored.scene_key != scene_key:  # the scene changed while paused: the rest certified in it
        from daemon.core.collision import CollisionWorld

        blocked = first_blocked(MotionValidator(CollisionWorld(sup.profile, scene)), curves_ahead(rest, 0))
        if blocked is not None:
            raise RequestError(
                "blocked",
                f"resume refused: the new scene blocks the rest of {p.plan_id}: {blocked.describe()}; "
                "stop and plan again",
            )
    plan = replace(p.stored.plan, trajectory=rest, start_rad=rest.waypoints_rad[0])
    table = build_table(rest, 1.0 / sup.settings.rate_hz, sup.settings.span_s)
    stored = StoredPlan(p.plan_id, plan, scene_key, p.label, table)
    sup.execute_stored(stored, resuming=p)
    return {"state": "resuming", "plan_id": p.plan_id, "computed_s": round(rest.motion_time_s, 4)}


def end_paused(sup: Supervisor, outcome: str, reason: str | None) -> None:
    """A paused motion that will not be resumed (a stop, a fault): its result, so whoever waits on
    it (pickctl, a cycle) sees it end. Under the supervisor's lock."""
    p = sup.paused
    if p is None:
        return
    sup.paused = None
    sup.unpaused.notify_all()
    if p.point is None:
        return
    traj = p.stored.plan.trajectory
    result = MotionResult(p.plan_id, p.label, traj.motion_time_s, None, [], outcome, reason, None, len(traj.segments))
    sup.record_event("pause_ended", plan_id=p.plan_id, outcome=outcome, reason=reason)
    sup.publish_result(result)


def when_unpaused(sup: Supervisor, cancelled, check, call):
    """call() once no pause holds a pick cycle between its steps, and again if a pause came between
    the two (execute or grip refused it `paused`); `check()` raises once the cycle is cancelled."""
    while True:
        sup.wait_unpaused(cancelled)
        check()
        try:
            return call()
        except RequestError as exc:
            if exc.code != "paused":
                raise
