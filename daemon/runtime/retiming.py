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
from typing import TYPE_CHECKING, Any

from daemon.core.retime import Bounds, PathPoint, retime_under_way
from daemon.rt import messages as m
from daemon.rt.table import build_table
from daemon.runtime.state import RequestError, State

if TYPE_CHECKING:
    from daemon.runtime.supervisor import Supervisor

# The time for the new timing's computation and its way to the tick (a few ms here; a busy host's
# planning thread may wait for the CPU longer): beyond it the hand-over row must still be ahead.
HAND_OVER_MARGIN_S = 0.15


def _refused(reason: str) -> RequestError:
    return RequestError("busy", f"speed refused: {reason}")


def retime_running(sup: Supervisor, bounds: Bounds) -> dict[str, Any]:
    """The motion under way timed again at `bounds` from a row ahead (what was done), or
    RequestError with the reason it cannot be, nothing changed."""
    with sup._lock:
        run = sup.run
        if run is None or sup.state != State.MOVING or run.stop_requested or sup.pausing is not None:
            raise _refused("no motion under way to time again")
        if not sup.hal_status.get("streams", True):
            raise _refused("the controller runs the motion as it was uploaded (program mode); set it while idle")
        table, traj, segment = run.plan.table, run.plan.plan.trajectory, run.segment
        line_start_ns = run.line_start_ns or run.start_ns
        period = table.period_s
    seg = table.segments[segment]
    now_ns = sup.now_ns()
    row = math.ceil(((now_ns - line_start_ns) * 1e-9 + HAND_OVER_MARGIN_S) / period) + table.ahead_rows
    if row >= seg.rows - 1:
        left_s = max(seg.rows - 1 - row + table.ahead_rows, 0) * period
        raise _refused(f"motion {run.plan.plan_id}'s line ends within {left_s:.2f} s, before a hand-over can be made")
    at = PathPoint(segment, float(seg.s[row]))
    rest = retime_under_way(traj, at, float(seg.sd_1_s[row]), bounds)
    rest_table = build_table(rest, period, sup.settings.span_s)
    reply = sup.requests.ask(
        lambda rid: m.HandOver(rid, run.run_id, segment, row, rest, rest_table), 2.0, "take the new timing"
    )
    if not reply.get("started"):
        raise _refused(str(reply.get("reason")))
    at_ns = line_start_ns + int(round(row * period * 1e9))
    with sup._lock:
        # the motion as computed: to the hand-over as planned, then the new timing
        run.computed_s = (at_ns - run.start_ns) * 1e-9 + rest.motion_time_s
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
