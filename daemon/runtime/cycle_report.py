"""The pick cycle's values: its settings, a fruit's report (what it cost, planned and measured),
and the cancellation that ends it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from daemon.core.cycle import CycleSettings


@dataclass(frozen=True)
class CycleRunSettings:
    cycle: CycleSettings = CycleSettings()
    grasp_attempts: int = 2
    plan_timeout_s: float = 60.0
    motion_timeout_s: float = 60.0
    gripper_timeout_s: float = 5.0  # the wait for the tick's answer (the tick has its own, shorter)
    rest_wait_s: float = 1.0  # a grip refused because the arm is not yet at rest is asked again this long
    # On a controller that queues steps (program mode): every step of a fruit, and the next fruit's,
    # on its queue ahead (daemon.runtime.cycle_chain); False: one step at a time, each awaited.
    chain: bool = True
    # A plan the arm waits for (the cycle's first, one after a skip) in two parts: the transfer
    # starts once the fruit's steps up to its retreat are planned, the to-drop is planned meanwhile.
    transfer_first: bool = True


@dataclass
class FruitReport:
    fruit: str
    outcome: str = "pending"  # pending | picking | picked | skipped | fault
    reason: str | None = None
    exposed_planning_s: float = 0.0
    exposed_upload_s: float = 0.0
    computed_s: float = 0.0  # motions and actions, as planned
    measured_s: float = 0.0  # motions as measured plus the gripper's actual times
    gripper_s: float = 0.0
    motions_computed_s: float = 0.0  # the arm's motions alone (detach included), planned and measured
    motions_measured_s: float = 0.0
    wall_s: float = 0.0  # the wall clock from its first step to its last: everything exposed included
    attempts: int = 0
    steps: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class CycleCancelled(Exception):
    pass


@dataclass
class EarlyTransfer:
    """A fruit's transfer started before the rest of its plan was there (_plan_while_moving)."""

    plan: Any  # the transfer's PickPlan (the FruitCycle's transfer step is this very plan)
    stored: Any  # its StoredPlan, executing
    asked_s: float  # when its execution was asked for (host monotonic)
    rest_ready_s: float | None = None  # when the rest of the fruit's plan was there

    def idle_s(self, result) -> float:
        """How long the arm waited at the transfer's goal for the rest of the plan: from the
        transfer's computed end (its start, as measured, plus its motion time) to the rest."""
        if self.rest_ready_s is None or result is None:
            return 0.0
        ended_s = self.asked_s + (result.start_latency_s or 0.0) + self.plan.trajectory.motion_time_s
        return max(0.0, self.rest_ready_s - ended_s)


def progress(runner) -> dict[str, Any]:
    """A cycle's progress (CycleRunner): its state, order, fruits and figures so far."""
    picked = [r for r in runner.reports.values() if r.outcome == "picked"]
    elapsed = (runner.ended_s or time.monotonic()) - runner.started_s
    out: dict[str, Any] = {
        "cycle_id": runner.cycle_id,
        # its end once it is over (its record closed): a "done" seen before was refused the next pick
        "state": runner.state if runner.finished or runner.state in ("planning", "running") else "running",
        "reason": runner.reason,
        "order": list(runner.order),
        "current": None if runner.current is None else {"fruit": runner.current[0], "step": runner.current[1]},
        "picked": len(picked),
        "skipped": [{"fruit": r.fruit, "reason": r.reason} for r in runner.reports.values() if r.outcome == "skipped"],
        "fruits": [runner.reports[n].to_dict() for n in (runner.order or runner.names) if n in runner.reports],
        "elapsed_s": elapsed,
        "estimate_s": runner.estimate_s,
    }
    if picked:
        measured = sum(r.measured_s for r in picked)
        out["seconds_per_fruit"] = measured / len(picked)
        out["fruits_per_hour"] = 3600.0 * len(picked) / measured if measured > 0 else None
        out["computed_s"] = sum(r.computed_s for r in picked)
        out["measured_s"] = measured
        # what the cart really spends: planning, uploads and link latency the arm waited for included
        out["wall_seconds_per_fruit"] = elapsed / len(picked)
        out["exposed_planning_s"] = sum(r.exposed_planning_s for r in runner.reports.values())
        out["exposed_upload_s"] = sum(r.exposed_upload_s for r in runner.reports.values())
    return out
