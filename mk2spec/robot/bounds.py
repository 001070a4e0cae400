"""How far any point of a robot capsule can move for a given change of the joints.

For a revolute joint J, a point P moves at speed |q'_J| * dist(P, axis_J). Summing over the joints
and integrating along any joint-space path (Schwarzer, Saha and Latombe, "Exact collision checking
of robot paths", 2002), a point of capsule k moves at most

    delta_k = sum_J rho[k, J] * |dq_J|,   rho[k, J] >= max over configurations of dist(P, axis_J)

for P on the capsule's segment. A capsule is its segment swept by a ball, so the whole capsule
stays inside the old capsule grown by delta_k, and its distance to anything static shrinks by at
most delta_k. The radii come from the chain by the triangle inequality: for capsule k on frame f
and joint J < f,

    rho[k, J] = dist(origin_{J+1}, axis_J) + sum_{i=J+1}^{f-1} |origin_{i+1} - origin_i| + max_end |P_end - origin_f|

and for J = f, the exact distance of the segment's ends from axis f (zero for the MK2 gripper,
which lies on its roll axis). Joints after f do not move capsule k.
"""

from __future__ import annotations

import math

import numpy as np

from mk2spec.robot.profile import RobotProfile, _origin_in_frame


def displacement_radii(profile: RobotProfile) -> np.ndarray:
    """rho (n_capsules, dof) in m per rad, as in the module docstring."""
    dof = profile.dof
    alpha, a, d = profile.alpha_rad, profile.a_m, profile.d_m
    # Offset of origin i+1 in frame i, i = 0..dof-1 (constant: d is along the joint axis).
    step = [_origin_in_frame(alpha, a, d, i, i + 1) for i in range(dof)]
    rho = np.zeros((len(profile.capsules), dof))
    for k, cap in enumerate(profile.capsules):
        f = cap.frame
        ends = (cap.from_m, cap.to_m)
        reach = max(float(np.linalg.norm(e)) for e in ends)
        for joint in range(1, f + 1):  # joint J rotates frame J about its z axis
            if joint == f:
                r = max(math.hypot(float(e[0]), float(e[1])) for e in ends)
            else:
                r = math.hypot(step[joint][0], step[joint][1])
                r += sum(float(np.linalg.norm(step[i])) for i in range(joint + 1, f))
                r += reach
            rho[k, joint - 1] = r
    return rho
