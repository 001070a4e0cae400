"""`pickctl scene show`: a 3D picture of a scene like the paper's Fig. 3.

Plants (convex prisms and extrusions) in green, clouds as green dots (their occupied voxels, subsampled), boxes
in grey, fruits as red spheres, the crate (the drop point) as a brown box under it, the arm's
capsules at the start (blue) and at the goal (orange), and the tool centre point's path of the
planned motions (black). Matplotlib, off screen (Agg).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from daemon.core.scene import Extrusion, Prism, Scene
from daemon.core.swept import swept_faces
from mk2spec.robot.kinematics import Kinematics
from mk2spec.robot.profile import RobotProfile

MAX_CLOUD_DOTS = 4000


def _solid_faces(p: Prism | Extrusion) -> list[np.ndarray]:
    verts = p.vertices_m()
    return [verts[face] for face in swept_faces(len(p.polygon_m))]


def _box_faces(center, size, yaw_deg: float = 0.0) -> list[np.ndarray]:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    half = 0.5 * np.asarray(size, dtype=float)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    v = (signs * half) @ rot.T + np.asarray(center, dtype=float)
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [v[list(q)] for q in quads]


def _sphere(ax, center, radius: float, color: str, alpha: float = 1.0) -> None:
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    ax.plot_surface(
        center[0] + radius * np.cos(u) * np.sin(w),
        center[1] + radius * np.sin(u) * np.sin(w),
        center[2] + radius * np.cos(w),
        color=color,
        alpha=alpha,
        linewidth=0,
        shade=True,
    )


def _arm(ax, kin: Kinematics, profile: RobotProfile, q_rad, color: str, label: str) -> None:
    """Each capsule as its axis (a thick line) with its end spheres, in the world frame."""
    rot, pos = kin.frames(np.asarray(q_rad))
    for k, cap in enumerate(profile.capsules):
        r, p = rot[0, cap.frame], pos[0, cap.frame]
        a, b = p + r @ cap.from_m, p + r @ cap.to_m
        ax.plot(*np.column_stack([a, b]), color=color, linewidth=3, label=label if k == 0 else None)
        for end in (a, b):
            _sphere(ax, end, cap.radius_m, color, alpha=0.35)


def draw(
    scene: Scene,
    profile: RobotProfile,
    output: str | Path,
    start_rad=None,
    goal_rad=None,
    tcp_paths: list[np.ndarray] | None = None,
    title: str | None = None,
) -> Path:
    """The picture, written to `output` (PNG); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    kin = Kinematics(profile)
    start = profile.home_rad if start_rad is None else np.asarray(start_rad)
    # The view: the arm, the fruits, the drop and the paths (plants and floors are clipped to it).
    pts = [kin.origins(start)[0], kin.tcp(start)[0]]
    pts += [np.asarray([f.position_m]) for f in scene.fruits]
    pts += [np.atleast_2d(path) for path in tcp_paths or []]
    if goal_rad is not None:
        pts.append(kin.origins(np.asarray(goal_rad))[0])
    if scene.drop is not None:
        crate = scene.drop.crate()
        pts.append(np.asarray([crate.center_m]) - [0, 0, 0.5 * crate.size_m[2]])
    allp = np.concatenate([p.reshape(-1, 3) for p in pts])
    mid = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
    half = 0.5 * float(np.max(allp.max(axis=0) - allp.min(axis=0))) + 0.15
    lo, hi = mid - half, mid + half

    def clip(faces):
        return [np.clip(f, lo, hi) for f in faces]

    fig = plt.figure(figsize=(9, 8))
    ax = fig.add_subplot(projection="3d")
    for p in scene.solids:
        faces = clip(_solid_faces(p))
        ax.add_collection3d(Poly3DCollection(faces, facecolor="tab:green", edgecolor="darkgreen", alpha=0.25))
    for c in scene.clouds:  # the occupied voxels' centres, at most MAX_CLOUD_DOTS of them
        pts = c.occupied_centres_m()
        pts = pts[:: max(1, len(pts) // MAX_CLOUD_DOTS)]
        ax.scatter(*pts.T, color="tab:green", s=1, alpha=0.3, depthshade=False)
    for b in scene.boxes:
        faces = clip(_box_faces(b.center_m, b.size_m, b.yaw_deg))
        ax.add_collection3d(Poly3DCollection(faces, facecolor="0.6", edgecolor="0.3", alpha=0.3))
    for f in scene.fruits:
        _sphere(ax, f.position_m, f.radius_m, "tab:red")
        ax.text(*(np.asarray(f.position_m) + [0, 0, f.radius_m + 0.02]), f.name, fontsize=7)
    if scene.drop is not None:
        d = np.asarray(scene.drop.position_m, dtype=float)
        crate = scene.drop.crate()
        faces = _box_faces(crate.center_m, crate.size_m)
        ax.add_collection3d(Poly3DCollection(faces, facecolor="tab:brown", alpha=0.2))
        ax.scatter(*d, color="tab:brown", marker="v", s=40, label="drop")
    _arm(ax, kin, profile, start, "tab:blue", "start")
    if goal_rad is not None:
        _arm(ax, kin, profile, goal_rad, "tab:orange", "goal")
    for k, path in enumerate(tcp_paths or []):
        ax.plot(*path.T, color="black", linewidth=1.2, label="TCP path" if k == 0 else None)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"scene {scene.name}")
    ax.legend(loc="upper left", fontsize=8)
    out = Path(output)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def tcp_path(profile: RobotProfile, trajectory, dt_s: float = 0.02) -> np.ndarray:
    """The TCP positions (N, 3) along a planned trajectory, sampled every dt_s."""
    t = np.arange(0.0, trajectory.motion_time_s + dt_s, dt_s)
    q, _, _ = trajectory.sample(np.minimum(t, trajectory.motion_time_s))
    return Kinematics(profile).tcp(q)[0]
