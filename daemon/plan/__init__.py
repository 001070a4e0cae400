"""Kinematic planning in joint space (OMPL-style pieces with narrow interfaces).

* `JointSpace`: bounds, sampling and the metric;
* a motion validator (`daemon.motion.MotionValidator`): state validity and straight-line checks;
* `AriadnesClew`: the planner, which sees only the space and the validator;
* `simplify`: waypoint removal, via-point tightening and placement of collision-free joints.
"""

from daemon.plan.aca import AcaSettings, AriadnesClew, PlannerResult
from daemon.plan.simplify import distribute_free_joints, remove_waypoints, tighten_via_points
from daemon.plan.space import JointSpace

__all__ = ["AcaSettings", "AriadnesClew", "JointSpace", "PlannerResult", "distribute_free_joints", "remove_waypoints",
           "tighten_via_points"]
