"""The robot profile as URDF, for the tools of the field (RViz, Foxglove's URDF layer, yourdfpy, MoveIt).

Links `base_link`, `link1`..`link{dof}` and `tcp`; revolute joints `joint1`..`joint{dof}` whose
origins are the modified-DH transforms (mk2spec.robot.frames), so link i's frame is DH frame i;
a fixed joint `tcp_joint` places the tool centre point. Limits: the profile's position bounds (rad),
Table 2's velocities (rad/s) and the profile's efforts (N m, `limits.effort_max_nm`).
URDF has no capsule: each capsule is a cylinder plus a sphere at each end, as collision and as
visual geometry, in the link of its frame.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from mk2spec.errors import InputError
from mk2spec.robot.frames import TCP_FRAME, joint_origins, link_name
from mk2spec.robot.profile import Capsule, RobotProfile


def _f(v: float) -> str:
    return repr(float(v))  # shortest exact round trip: the FK of the file is the profile's to the last bit


def _origin(parent: ET.Element, xyz, rpy=(0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=" ".join(_f(v) for v in xyz), rpy=" ".join(_f(v) for v in rpy))


def _capsule_geometry(link: ET.Element, cap: Capsule) -> None:
    """Cylinder along the segment (URDF cylinders lie along their z) and a sphere at each end."""
    p0, p1 = np.asarray(cap.from_m, dtype=float), np.asarray(cap.to_m, dtype=float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    parts = []
    if length > 1e-9:
        u = axis / length
        pitch, yaw = math.acos(max(-1.0, min(1.0, float(u[2])))), math.atan2(float(u[1]), float(u[0]))
        parts.append(("cylinder", {"radius": _f(cap.radius_m), "length": _f(length)}, 0.5 * (p0 + p1), (0, pitch, yaw)))
    for end, where in ((p0, "from"), (p1, "to")):
        parts.append((f"sphere {where}", {"radius": _f(cap.radius_m)}, end, (0.0, 0.0, 0.0)))
    for kind in ("collision", "visual"):
        for part, attrs, xyz, rpy in parts:
            shape = part.split()[0]
            el = ET.SubElement(link, kind, name=f"{cap.name}: {part}")
            _origin(el, xyz, rpy)
            ET.SubElement(ET.SubElement(el, "geometry"), shape, **attrs)


def urdf(profile: RobotProfile, name: str | None = None) -> str:
    """The URDF document of `profile` (a string, XML declaration included)."""
    if profile.effort_max_nm is None:
        raise InputError("robot profile: limits.effort_max_nm is missing: URDF needs each joint's effort (N m)")
    robot = ET.Element("robot", name=name or profile.name.lower().replace(" ", "_"))
    links = {}
    for frame in range(profile.dof + 1):
        links[frame] = ET.SubElement(robot, "link", name=link_name(frame))
    ET.SubElement(robot, "link", name=TCP_FRAME)
    for cap in profile.capsules:
        _capsule_geometry(links[cap.frame], cap)
    for i, o in enumerate(joint_origins(profile)):
        joint = ET.SubElement(robot, "joint", name=f"joint{i + 1}", type="revolute")
        ET.SubElement(joint, "parent", link=o.parent)
        ET.SubElement(joint, "child", link=o.child)
        _origin(joint, o.xyz_m, (o.roll_rad, 0.0, 0.0))
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(
            joint,
            "limit",
            lower=_f(profile.position_min_rad[i]),
            upper=_f(profile.position_max_rad[i]),
            velocity=_f(profile.velocity_max_rad_s[i]),
            effort=_f(profile.effort_max_nm[i]),
        )
    tcp = ET.SubElement(robot, "joint", name="tcp_joint", type="fixed")
    ET.SubElement(tcp, "parent", link=link_name(profile.dof))
    ET.SubElement(tcp, "child", link=TCP_FRAME)
    _origin(tcp, profile.tcp_m)
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
