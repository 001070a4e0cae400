"""A running motion timed again without stopping: the speed override applied to the motion under
way (issue #32). The arm goes on along the same path from a row a little ahead, its position and
velocity continuous there, at the new bounds (after a brake at the joints' own bounds where it
is faster than they allow: daemon.core.retime.retime_under_way).

The hand-over row is chosen beyond what the drive holds when the command reaches the tick: the
rows the drive has are the ones it would have had (a replaced future would go to the drive in
one burst, ~90 ms of the MK2 stream's line, the burst the stop's rows once were), and the new
rows follow them as the window moves on. So a speed change takes effect `ahead_rows` (the span
and the stop beyond it, 0.3-0.6 s) plus `HAND_OVER_MARGIN_S` after it is asked for. A motion
whose line ends sooner, a stop under way, or a program-mode controller (it runs the motion as it
was uploaded) refuse the change with the reason, and nothing changes: not the motion, not the
override.
"""

from __future__ import annotations

import math
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from daemon.core.retime import Bounds, PathPoint, retime_under_way
from daemon.rt import messages as m
from daemon.rt.table import build_table
from daemon.runtime.state import RequestError, State

if TYPE_CHECKING:
    from daemon.runtime.supervisor import Supervisor

# The time for the new timing's computation and its way to the tick (a few ms here; a busy host's
# planning thread may wait for the CPU longer): beyond it the hand-over row must still be ahead.
HAND_OVER_MARGIN_S = 0.15


REPLACE_PLANNING_S = 0.4  # a new goal's plan must be ready this long after the request (the planner: ms to 0.3 s)


def _refused(reason: str, what: str = "speed") -> RequestError:
    return RequestError("busy", f"{what} refused: {reason}")


def _hand_over_row(sup: Supervisor, margin_s: float, what: str):
    """The run under way and the row of its line to hand over at: beyond what the drive holds
    when the command reaches the tick (module docstring); RequestError where there is none."""
    with sup._lock:
        run = sup.run
        if run is None or sup.state != State.MOVING or run.stop_requested or sup.pausing is not None:
            raise _refused("no motion under way to time again", what)
        table, segment = run.plan.table, run.segment
        line_start_ns = run.line_start_ns or run.start_ns
    seg = table.segments[segment]
    now_ns = sup.now_ns()
    row = math.ceil(((now_ns - line_start_ns) * 1e-9 + margin_s) / table.period_s) + table.ahead_rows
    if row >= seg.rows - 1:
        left_s = max(seg.rows - 1 - row + table.ahead_rows, 0) * table.period_s
        raise _refused(
            f"motion {run.plan.plan_id}'s line ends within {left_s:.2f} s, before a hand-over can be made", what
        )
    return run, segment, row, line_start_ns, now_ns


def _hand_over(sup: Supervisor, run, segment: int, row: int, line_start_ns: int, plan, what: str) -> int:
    """The new timing (or motion) to the tick, from `row`; when it takes over (RequestError if the
    tick refuses it: that row already streamed, the run over). The run's plan becomes the new one
    when the tick reports the hand-over (follow.py: a stop before it stops the old one)."""
    table = build_table(plan.trajectory, run.plan.table.period_s, sup.settings.span_s)
    reply = sup.requests.ask(
        lambda rid: m.HandOver(rid, run.run_id, segment, row, plan.trajectory, table), 2.0, "take the new timing"
    )
    if not reply.get("started"):
        raise _refused(str(reply.get("reason")), what)
    at_ns = line_start_ns + int(round(row * table.period_s * 1e9))
    with sup._lock:
        run.handing_over = replace(run.plan, plan=plan, table=table)
        # the motion as computed: to the hand-over as planned, then the new timing
        run.computed_s = (at_ns - run.start_ns) * 1e-9 + plan.trajectory.motion_time_s
    return at_ns


def _program_mode(sup: Supervisor) -> bool:
    return not sup.hal_status.get("streams", True)


def retime_running(sup: Supervisor, bounds: Bounds) -> dict[str, Any]:
    """The motion under way timed again at `bounds` from a row ahead (what was done), or
    RequestError with the reason it cannot be, nothing changed (program mode among them: the
    controller runs the motion as it was uploaded)."""
    if _program_mode(sup):
        # A pause and an immediate resume at the new speed was tried (2026-12-25): beside two hogs
        # the rest's first point was 16-43 counts from the arm in 4 of 6 runs and the controller
        # refused it NOT AT START (10 allowed); the cause was not found. Refused until it is.
        raise _refused("the controller runs the motion as it was uploaded (program mode); set it while idle")
    run, segment, row, line_start_ns, now_ns = _hand_over_row(sup, HAND_OVER_MARGIN_S, "speed")
    seg = run.plan.table.segments[segment]
    at = PathPoint(segment, float(seg.s[row]))
    rest = retime_under_way(run.plan.plan.trajectory, at, float(seg.sd_1_s[row]), bounds)
    at_ns = _hand_over(sup, run, segment, row, line_start_ns, replace(run.plan.plan, trajectory=rest), "speed")
    sup.record_event(
        "retimed",
        plan_id=run.plan.plan_id,
        override=bounds.override,
        segment=segment,
        row=row,
        at_ns=at_ns,
        start_ns=run.start_ns,
        rest_computed_s=round(rest.motion_time_s, 4),
        computed_s=round(run.computed_s, 4),
    )
    return {
        "running": "timed again",
        "hand_over_in_s": round((at_ns - now_ns) * 1e-9, 3),
        "rest_computed_s": round(rest.motion_time_s, 4),
        "computed_s": round(run.computed_s, 4),
    }


def replace_running(sup: Supervisor, target, seed: int, bounds: Bounds) -> dict[str, Any]:
    """A new goal for the motion under way, without stopping (daemon.core.handover): planned from
    its state at a row ahead, certified, and handed over there; RequestError with the reason (the
    plan's own, or too late for the hand-over) while the motion goes on unchanged. In program
    mode the motion stops on its path and the new one, planned from there, goes up (`program`)."""
    with sup._lock:
        if sup.cycle is not None and not sup.cycle.finished:
            raise _refused(f"pick cycle {sup.cycle.cycle_id} runs its own motions; stop it first", "replace")
    if _program_mode(sup):
        return _replace_in_program_mode(sup, target, seed)
    run, segment, row, line_start_ns, now_ns = _hand_over_row(sup, HAND_OVER_MARGIN_S + REPLACE_PLANNING_S, "replace")
    seg = run.plan.table.segments[segment]
    here, velocity = seg.position_rad[row], seg.velocity_rad_s[row]
    speed = float(np.linalg.norm(velocity))
    if speed < 1e-3:
        raise _refused(f"the motion is at rest at the hand-over row {row}: stop, then plan anew", "replace")
    budget_s = (line_start_ns + row * run.plan.table.period_s * 1e9 - now_ns) * 1e-9 - HAND_OVER_MARGIN_S
    future = sup.worker.submit_handover(
        sup.scene_key, sup.scene_dict, here, velocity / speed, speed * speed, target, bounds, seed
    )
    try:
        plan = future.result(timeout=max(budget_s, 0.0))
    except FutureTimeout:
        raise _refused(
            f"the new goal was not planned within the {budget_s:.2f} s before the hand-over; the motion goes on",
            "replace",
        ) from None
    at_ns = _hand_over(sup, run, segment, row, line_start_ns, plan, "replace")
    sup.record_event(
        "replaced",
        plan_id=run.plan.plan_id,
        at_ns=at_ns,
        start_ns=run.start_ns,
        goal_deg=plan.goal_rad,
        rest_computed_s=round(plan.trajectory.motion_time_s, 4),
        computed_s=round(run.computed_s, 4),
    )
    return {
        "plan_id": run.plan.plan_id,
        "replaced": True,
        "hand_over_in_s": round((at_ns - now_ns) * 1e-9, 3),
        "plan": plan,
    }


def _replace_in_program_mode(sup: Supervisor, target, seed: int) -> dict[str, Any]:
    """The controller's queue cannot take a new motion in the middle of one: the motion stops on
    its path (its abort, `stopped`), the new one is planned from there and uploaded (its upload
    is its start latency, ~1-1.5 s at 9600 baud)."""
    with sup._lock:
        run = sup.run
        if run is None or sup.state != State.MOVING or run.stop_requested:
            raise _refused("no motion under way to replace", "replace")
        was = run.plan.plan_id
    sup.stop()
    sup.wait_result(was, 30.0)
    stored = sup.plan(target, seed=seed, label=f"{was} replaced")
    sup.execute(stored.plan_id)
    sup.record_event("replaced", plan_id=was, new_plan_id=stored.plan_id, stopped_first=True)
    return {
        "plan_id": stored.plan_id,
        "replaced": True,
        "stopped_first": True,
        "hand_over_in_s": None,
        "plan": stored.plan,
    }
