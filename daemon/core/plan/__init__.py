"""Kinematic planning in joint space (OMPL-style pieces with narrow interfaces).

* `JointSpace`: bounds, sampling and the metric;
* a motion validator (`daemon.core.line_validator.MotionValidator`): state validity and straight-line checks;
* `AriadnesClew`: the planner, which sees only the space and the validator;
* `simplify`: waypoint removal, via-point tightening and placement of collision-free joints;
* `Experience`: the certified lines of earlier answers in one world, a roadmap for later queries.
"""

from daemon.core.plan.aca import AcaSettings, AriadnesClew, PlannerResult
from daemon.core.plan.experience import Experience
from daemon.core.plan.simplify import (
    distribute_free_joints,
    remove_waypoints,
    tighten_via_points,
)
from daemon.core.plan.space import JointSpace

__all__ = [
    "AcaSettings",
    "AriadnesClew",
    "Experience",
    "JointSpace",
    "PlannerResult",
    "distribute_free_joints",
    "remove_waypoints",
    "tighten_via_points",
]
