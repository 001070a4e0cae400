"""JSON shapes shared by the CLI, the control socket and the records."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from daemon.core.cycle import CycleAction
from daemon.core.pick import (
    CartesianTarget,
    FruitTarget,
    JointTarget,
    PickPlan,
    Target,
    degrees,
)
from mk2spec.errors import InputError


def plan_to_dict(plan: PickPlan, dt_s: float | None = None) -> dict[str, Any]:
    """A plan as JSON; with dt_s, its `trajectory` sampled at that period too."""
    traj = plan.trajectory
    out = {
        "scene": plan.scene_name,
        "motion": plan.motion,
        "start_deg": degrees(plan.start_rad),
        "goal_deg": degrees(plan.goal_rad),
        "waypoints_deg": [degrees(w) for w in traj.waypoints_rad],
        "segments": [
            {
                "duration_s": seg.duration_s,
                "limiting_joint": seg.limiting_joint + 1 if seg.limiting_joint >= 0 else None,
                "profile": seg.profile,
                "lower_bound_s": seg.lower_bound_s,
                "line_cost_s": seg.line_cost_s,
            }
            for seg in traj.segments
        ],
        "settle_s": traj.settle_s,
        "motion_time_s": traj.motion_time_s,
        "planning_time_s": plan.planning_time_s,
        "timing_time_s": plan.timing_time_s,
        "landmarks": plan.landmarks,
        "line_checks": plan.line_checks,
        "notes": list(plan.notes),
    }
    if plan.optimization is not None:
        o = plan.optimization
        out["optimization"] = {
            "first_solution_s": o.first_solution_s,
            "first_motion_time_s": o.first_motion_time_s,
            "rounds": o.rounds,
            "best_motion_time_s": list(o.best_motion_time_s),
        }
    if dt_s is not None:
        out["trajectory"] = trajectory_samples(plan, dt_s)
    return out


def _numbers(value: Any, n: int, field: str) -> list[float]:
    if (
        not isinstance(value, list)
        or len(value) != n
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise InputError(f"{field}: expected a list of {n} finite numbers, got {value!r}")
    return [float(v) for v in value]


TARGET_FIELDS = ("to_deg", "to_fruit", "to_xyz")


def target_from_request(req: dict[str, Any], dof: int) -> Target:
    """One of to_deg (joint angles), to_fruit (a name) or to_xyz (m), with approach and roll_deg."""
    given = [k for k in TARGET_FIELDS if k in req]
    if len(given) != 1:
        raise InputError(f"target: give exactly one of {', '.join(TARGET_FIELDS)} (got {', '.join(given) or 'none'})")
    approach = tuple(_numbers(req["approach"], 3, "approach")) if req.get("approach") is not None else None
    roll = req.get("roll_deg", 0.0)
    if isinstance(roll, bool) or not isinstance(roll, (int, float)):
        raise InputError(f"roll_deg: expected a number, got {roll!r}")
    if "to_deg" in req:
        return JointTarget(np.radians(_numbers(req["to_deg"], dof, "to_deg")))
    if "to_fruit" in req:
        if not isinstance(req["to_fruit"], str):
            raise InputError(f"to_fruit: expected a fruit name, got {req['to_fruit']!r}")
        return FruitTarget(req["to_fruit"], approach, math.radians(roll))
    return CartesianTarget(tuple(_numbers(req["to_xyz"], 3, "to_xyz")), approach, math.radians(roll), "to_xyz")


def trajectory_samples(plan: PickPlan, dt_s: float) -> dict[str, Any]:
    """The motion sampled from its start to its end at the loop period (full float precision)."""
    traj = plan.trajectory
    n = int(math.floor(traj.motion_time_s / dt_s + 1e-9)) + 1
    t = np.arange(n) * dt_s
    if t[-1] < traj.motion_time_s - 1e-12:
        t = np.append(t, traj.motion_time_s)
    q, _, _ = traj.sample(t)
    return {"dt_s": dt_s, "positions_deg": np.degrees(q).tolist()}


def cycle_to_dict(cycle, dt_s: float) -> dict[str, Any]:
    """A daemon.core.cycle.CyclePlan as the JSON of `pickctl plan --cycle --json`."""
    motions, actions = [], []
    for fc in cycle.fruits:
        for step in fc.steps:
            if isinstance(step, CycleAction):
                action = {"fruit": step.fruit, "kind": step.kind, "duration_s": step.duration_s}
                if step.plan is not None:  # the detach's own motion (pull or twist)
                    action["waypoints_deg"] = [degrees(w) for w in step.plan.waypoints_rad]
                    action["trajectory"] = trajectory_samples(step.plan, dt_s)
                actions.append(action)
            else:
                motions.append(
                    {
                        "fruit": step.fruit,
                        "kind": step.kind,
                        "waypoints_deg": [degrees(w) for w in step.plan.waypoints_rad],
                        "motion_time_s": step.plan.trajectory.motion_time_s,
                        # the stop at its end (as at a via point): cycle_time_s counts it
                        "settle_s": step.duration_s - step.plan.trajectory.motion_time_s,
                        "trajectory": trajectory_samples(step.plan, dt_s),
                    }
                )
    return {
        "sequence": list(cycle.sequence),
        "skipped": [{"fruit": s.fruit, "reason": s.reason} for s in cycle.skipped],
        "motions": motions,
        "actions": actions,
        "cycle_time_s": cycle.cycle_time_s,
        "seconds_per_fruit": cycle.seconds_per_fruit,
        "fruits_per_hour": 3600.0 / cycle.seconds_per_fruit if cycle.seconds_per_fruit else 0.0,
        "estimate_s": cycle.estimate_s,
        # No cycle of these fruits is faster (daemon.core.cycle.FruitCycle.lower_bound_s), and how
        # far this one is from it.
        "lower_bound_s": cycle.lower_bound_s,
        "lower_bound_ratio": cycle.cycle_time_s / cycle.lower_bound_s if cycle.lower_bound_s > 0 else None,
        "planning_time_s": cycle.planning_time_s,
        "fruits": [
            {
                "fruit": fc.fruit,
                "time_s": fc.time_s,
                "lower_bound_s": fc.lower_bound_s,
                "planning_time_s": fc.planning_time_s,
                "max_tcp_deviation_m": fc.max_tcp_deviation_m,
            }
            for fc in cycle.fruits
        ],
    }
