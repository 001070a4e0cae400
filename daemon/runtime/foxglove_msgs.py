"""Foxglove's well-known schemas for what pickd records and shows live (foxglove-sdk's messages).

- `frame_transforms`: foxglove.FrameTransforms, every link frame of one joint state
  (mk2spec.robot.frames: base_link -> link1 .. link5 -> tcp), for Foxglove's 3D panel.
- `scene_update`: foxglove.SceneUpdate, the scene's plants (triangle lists: convex prisms and extrusions), boxes
  (cubes), fruits (spheres), the crate under the drop point, and the arm's capsules (a cylinder
  and two spheres each, frame-locked to their link, so they move with /tf).
- `point_cloud`: foxglove.PointCloud, one cloud of the scene as the planner holds it: its
  occupied voxels' centres (float32 x, y, z in base_link; the voxel size in the frame's name is
  not Foxglove's: the record's `scene` event says it).
- `log`: foxglove.Log, one event (structlog style: the event name, then key=value fields).

Timestamps are epoch ns (what Foxglove shows as the time of day).
"""

from __future__ import annotations

import math

import numpy as np
from foxglove import messages as fm

from daemon.core.meshes import solid_triangles
from daemon.core.scene import Scene
from mk2spec.robot.frames import BASE_FRAME, JointOrigin, link_name, link_transforms
from mk2spec.robot.profile import RobotProfile

_LEVELS = {"debug": fm.LogLevel.Debug, "info": fm.LogLevel.Info, "warning": fm.LogLevel.Warning}
_LEVELS |= {"error": fm.LogLevel.Error, "critical": fm.LogLevel.Fatal}


def stamp(t_epoch_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_epoch_ns // 1_000_000_000, nsec=t_epoch_ns % 1_000_000_000)


def _v(x) -> fm.Vector3:
    return fm.Vector3(x=float(x[0]), y=float(x[1]), z=float(x[2]))


def _q(xyzw) -> fm.Quaternion:
    return fm.Quaternion(x=xyzw[0], y=xyzw[1], z=xyzw[2], w=xyzw[3])


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def frame_transforms(
    profile: RobotProfile, q_rad, t_epoch_ns: int, origins: tuple[JointOrigin, ...] | None = None
) -> fm.FrameTransforms:
    ts = stamp(t_epoch_ns)
    return fm.FrameTransforms(
        transforms=[
            fm.FrameTransform(
                timestamp=ts,
                parent_frame_id=t.parent,
                child_frame_id=t.child,
                translation=_v(t.translation_m),
                rotation=_q(t.rotation_xyzw),
            )
            for t in link_transforms(profile, q_rad, origins)
        ]
    )


def _z_to(u) -> tuple[float, float, float, float]:
    """The quaternion turning +z onto the unit vector u (x, y, z, w)."""
    u = np.asarray(u, dtype=float)
    w = 1.0 + float(u[2])
    if w < 1e-9:  # u = -z: half a turn about x
        return (1.0, 0.0, 0.0, 0.0)
    q = np.array([-float(u[1]), float(u[0]), 0.0, w])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def _pose(position, xyzw=(0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=_v(position), orientation=_q(xyzw))


def _solid_triangles(solid) -> list[fm.Point3]:
    """A prism or extrusion's faces as a triangle list (daemon.core.swept)."""
    return [fm.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in solid_triangles(solid).reshape(-1, 3)]


_XYZ = [
    fm.PackedElementField(name=n, offset=4 * i, type=fm.PackedElementFieldNumericType.Float32)
    for i, n in enumerate("xyz")
]


def point_cloud(cloud, t_epoch_ns: int) -> fm.PointCloud:
    """A cloud's occupied voxels' centres (daemon.core.occupancy.OccupancyField) as Foxglove's."""
    centres = np.ascontiguousarray(cloud.occupied_centres_m(), dtype="<f4")
    return fm.PointCloud(
        timestamp=stamp(t_epoch_ns),
        frame_id=BASE_FRAME,
        pose=_pose((0, 0, 0)),
        point_stride=12,
        fields=_XYZ,
        data=centres.tobytes(),
    )


def scene_update(scene: Scene, profile: RobotProfile, t_epoch_ns: int) -> fm.SceneUpdate:
    ts = stamp(t_epoch_ns)
    entities = []

    def entity(eid: str, frame: str = BASE_FRAME, locked: bool = False, **primitives) -> None:
        entities.append(fm.SceneEntity(timestamp=ts, frame_id=frame, id=eid, frame_locked=locked, **primitives))

    green = _color(0.2, 0.6, 0.2, 0.4)
    for p in scene.solids:
        entity(
            f"plant/{p.name}",
            triangles=[fm.TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_solid_triangles(p), color=green)],
        )
    for b in scene.boxes:
        yaw = math.radians(b.yaw_deg)
        entity(
            f"box/{b.name}",
            cubes=[
                fm.CubePrimitive(
                    pose=_pose(b.center_m, (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))),
                    size=_v(b.size_m),
                    color=_color(0.6, 0.6, 0.6, 0.5),
                )
            ],
        )
    for f in scene.fruits:
        d = 2.0 * f.radius_m
        entity(
            f"fruit/{f.name}",
            spheres=[fm.SpherePrimitive(pose=_pose(f.position_m), size=_v((d, d, d)), color=_color(0.85, 0.1, 0.1))],
        )
    if scene.drop is not None:
        crate = scene.drop.crate()
        entity(
            "crate",
            cubes=[
                fm.CubePrimitive(pose=_pose(crate.center_m), size=_v(crate.size_m), color=_color(0.55, 0.35, 0.15, 0.4))
            ],
        )
    blue = _color(0.15, 0.4, 0.8, 0.6)
    for k, cap in enumerate(profile.capsules):
        p0, p1 = np.asarray(cap.from_m, dtype=float), np.asarray(cap.to_m, dtype=float)
        axis, d = p1 - p0, 2.0 * cap.radius_m
        length = float(np.linalg.norm(axis))
        cylinders = []
        if length > 1e-9:
            cylinders.append(
                fm.CylinderPrimitive(
                    pose=_pose(0.5 * (p0 + p1), _z_to(axis / length)),
                    size=_v((d, d, length)),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=blue,
                )
            )
        spheres = [fm.SpherePrimitive(pose=_pose(e), size=_v((d, d, d)), color=blue) for e in (p0, p1)]
        entity(f"arm/{k}/{cap.name}", link_name(cap.frame), True, cylinders=cylinders, spheres=spheres)
    return fm.SceneUpdate(entities=entities)


def log(t_epoch_ns: int, event: str, level: str = "info", **fields) -> fm.Log:
    text = " ".join([event, *(f"{k}={v}" for k, v in fields.items())])
    return fm.Log(timestamp=stamp(t_epoch_ns), level=_LEVELS.get(level, fm.LogLevel.Info), message=text, name="pickd")
