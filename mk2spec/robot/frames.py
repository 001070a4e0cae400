"""The arm's named frames, as the robotics tools see them: one transform per joint, parent to child.

`base_link` is frame 0 of the modified-DH chain (the scene frame), `link{i}` is DH frame i and
`tcp` is the tool centre point, fixed in frame 5 (with frame 5's orientation). Each joint's
transform T(i-1, i) = RotX(alpha[i-1]) TransX(a[i-1]) RotZ(theta_i) TransZ(d_i) is split, as URDF
does, into a fixed origin (translation RotX(alpha)(a, 0, d), rotation RotX(alpha)) followed by the
joint's rotation about its own z axis (RotZ and TransZ commute).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mk2spec.robot.profile import RobotProfile

BASE_FRAME = "base_link"
TCP_FRAME = "tcp"


def link_name(frame: int) -> str:
    """The name of DH frame `frame` (0 is the base)."""
    return BASE_FRAME if frame == 0 else f"link{frame}"


@dataclass(frozen=True)
class JointOrigin:
    """Joint i's fixed origin in its parent's frame (URDF's <origin xyz rpy>)."""

    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    roll_rad: float  # about x: the DH twist alpha[i-1]


@dataclass(frozen=True)
class Transform:
    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


def joint_origins(profile: RobotProfile) -> tuple[JointOrigin, ...]:
    out = []
    for i in range(profile.dof):
        alpha, a, d = float(profile.alpha_rad[i]), float(profile.a_m[i]), float(profile.d_m[i])
        out.append(JointOrigin(link_name(i), link_name(i + 1), (a, -math.sin(alpha) * d, math.cos(alpha) * d), alpha))
    return tuple(out)


def link_transforms(profile: RobotProfile, q_rad, origins: tuple[JointOrigin, ...] | None = None) -> list[Transform]:
    """Every link frame of one configuration: base_link -> link1 -> ... -> link{dof} -> tcp.

    Rotation of joint i: RotX(alpha) RotZ(theta) as a quaternion (x, y, z, w), the Hamilton
    product of (sin(alpha/2), 0, 0, cos(alpha/2)) and (0, 0, sin(theta/2), cos(theta/2)).
    Plain floats: five joints, called for every recorded joint state."""
    origins = origins or joint_origins(profile)
    out = []
    for o, theta in zip(origins, [float(v) for v in q_rad], strict=True):
        sa, ca = math.sin(0.5 * o.roll_rad), math.cos(0.5 * o.roll_rad)
        st, ct = math.sin(0.5 * theta), math.cos(0.5 * theta)
        out.append(Transform(o.parent, o.child, o.xyz_m, (sa * ct, -sa * st, ca * st, ca * ct)))
    tcp = tuple(float(v) for v in profile.tcp_m)
    out.append(Transform(link_name(profile.dof), TCP_FRAME, tcp, (0.0, 0.0, 0.0, 1.0)))
    return out
