"""The rest of a motion, timed again along its own path: what a pause's resume and the speed
override do (issue #32). The path is the one the plan proved free; only its timing changes, so
nothing new needs a certificate.

A speed override F in (0, 1] times a motion with every joint's velocity bound F v_i and
acceleration bound F^2 a_i (eqs. 4-8 scaled): from rest that is the same motion, F times slower
(every profile of eqs. 11-23 and every TOPP pass scales so: x = s'^2 by F^2, t by 1/F), the
scaled joint trajectory controller's speed scaling made a plan of its own. A motion under way that
is faster than its scaled bounds allow first brakes along the path at the joints' own bounds,
then goes on at the scaled ones (daemon.core.topp.parameterize's `brake_amax`).

- `resume_trajectory`: from rest at a point of the path (where a pause stopped the arm) to the
  goal. The rest of a line motion is lines again (the paper's, eqs. 11-23, stops at its via points
  and their settle); the rest of a smooth motion is its path's tail, timed by TOPP.
- `retime_under_way`: from a point of the path at the path speed s' the motion has there (the
  hand-over of a live speed change): TOPP from s'^2 on the rest of the path, a smooth motion
  (a line motion's rest: its lines, at rest at each corner, daemon.core.smooth.build_path).
- `locate`: where on a segment's path a measured position is (the arm at rest after a pause
  stands on the path within the drive's brake's tenths of a degree; the rest starts from there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.smooth import BlendedPath, SmoothTrajectory, build_path, time_smooth
from daemon.core.timing import Trajectory, time_path
from mk2spec.errors import InputError
from mk2spec.motion import MotionKind

OVERRIDE_MIN = 0.05  # the slowest speed override: below it a motion is a pause
OVERRIDE_MAX = 1.0


def check_override(value) -> float:
    """A speed override from a request or a setting: a number in [0.05, 1.0], else InputError
    naming the value and the range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise InputError(f"speed override: expected a number in [{OVERRIDE_MIN}, {OVERRIDE_MAX}], got {value!r}")
    if not OVERRIDE_MIN <= value <= OVERRIDE_MAX:
        raise InputError(f"speed override: {value:g} is outside [{OVERRIDE_MIN}, {OVERRIDE_MAX}]")
    return float(value)


@dataclass(frozen=True)
class Bounds:
    """The joint bounds a motion is timed with: the profile's, scaled by a speed override."""

    velocity_max_rad_s: np.ndarray
    acceleration_max_rad_s2: np.ndarray
    brake_rad_s2: np.ndarray  # the joints' own acceleration bounds: a brake onto slower bounds
    settle_s: float
    arrival: tuple[np.ndarray, float] | None
    override: float = 1.0

    @classmethod
    def of(cls, profile, override: float = 1.0) -> Bounds:
        f = check_override(override)
        a = np.asarray(profile.acceleration_max_rad_s2, dtype=float)
        return cls(
            np.asarray(profile.velocity_max_rad_s, dtype=float) * f,
            a * f * f,
            a,
            profile.settle_time_s,
            profile.arrival,
            f,
        )


@dataclass(frozen=True)
class PathPoint:
    """A point of a motion's path: its segment and that segment's own path parameter (a line's s
    in [0, 1] of eq. 10; a smooth motion's arc length along its blended path, rad)."""

    segment: int
    s: float


def _curve(traj) -> BlendedPath:
    return traj.segments[0].path


def point_rad(traj, at: PathPoint) -> np.ndarray:
    """The joint position of a point of the path."""
    if traj.kind is MotionKind.SMOOTH:
        return _curve(traj).evaluate(at.s)[0][0]
    seg = traj.segments[at.segment]
    return seg.start_rad + at.s * seg.delta_rad


def locate(traj, segment: int, q_rad: np.ndarray, within: tuple[float, float] | None = None) -> PathPoint:
    """The point of segment `segment`'s path nearest to `q_rad`: on a line the projection onto it
    (eq. 10), on a curve the nearest of dense samples, refined on their neighbours (`within`: the
    stretch of the path to search, the stop's own, so a path that passes near one place twice is
    not confused)."""
    q = np.asarray(q_rad, dtype=float)
    if traj.kind is not MotionKind.SMOOTH:
        seg = traj.segments[segment]
        d = seg.delta_rad
        s = float(np.dot(q - seg.start_rad, d) / max(float(np.dot(d, d)), 1e-300))
        return PathPoint(segment, float(np.clip(s, 0.0, 1.0)))
    path = _curve(traj)
    lo, hi = (0.0, path.length) if within is None else (max(0.0, within[0]), min(path.length, within[1]))
    for _ in range(3):  # 400 samples, then 400 between the neighbours of the nearest, twice
        s = np.linspace(lo, hi, 401)
        k = int(np.argmin(np.linalg.norm(path.evaluate(s)[0] - q, axis=1)))
        lo, hi = s[max(k - 1, 0)], s[min(k + 1, 400)]
    return PathPoint(0, float(s[k]))


def remaining_waypoints(traj: Trajectory, at: PathPoint) -> np.ndarray:
    """A line motion's via points and goal after `at`, with `at` itself first."""
    here = point_rad(traj, at)
    after = traj.waypoints_rad[at.segment + 1 :]
    if np.allclose(after[0], here, atol=1e-12):
        after = after[1:]
    if not len(after):
        raise ValueError("nothing is left of the motion: the point is its goal")
    return np.vstack([here, after])


def resume_trajectory(
    traj, at: PathPoint, bounds: Bounds, from_rad: np.ndarray | None = None
) -> Trajectory | SmoothTrajectory:
    """From rest at `at` to the goal along the same path, in minimum time at `bounds`; with
    `from_rad` (where the arm stands, a few counts off the path: a program-mode controller stops
    along its own segments) from exactly there, a straight run onto the path first."""
    if traj.kind is MotionKind.SMOOTH:
        tail = _curve(traj).tail(at.s)
        return time_smooth(
            tail if from_rad is None else tail.from_point(from_rad),
            bounds.velocity_max_rad_s,
            bounds.acceleration_max_rad_s2,
            traj.settle_s,
            arrival=bounds.arrival,
            brake_amax=bounds.brake_rad_s2,
        )
    waypoints = remaining_waypoints(traj, at)
    if from_rad is not None:
        waypoints[0] = from_rad
    return time_path(
        waypoints,
        bounds.velocity_max_rad_s,
        bounds.acceleration_max_rad_s2,
        traj.settle_s,
        bounds.arrival,
    )


def retime_plan(traj, bounds: Bounds) -> Trajectory | SmoothTrajectory:
    """A whole motion from rest, at `bounds` (a plan made under a speed override)."""
    if bounds.override == 1.0 or not traj.segments:
        return traj
    return resume_trajectory(traj, PathPoint(0, 0.0), bounds)


def retime_under_way(traj, at: PathPoint, path_speed: float, bounds: Bounds) -> SmoothTrajectory:
    """From `at`, where the motion moves at path speed `path_speed` (its s'), to the goal along
    the same path in minimum time at `bounds` (after a brake at the joints' own bounds where it
    is faster than they allow): the position and velocity continuous at `at`."""
    if traj.kind is MotionKind.SMOOTH:
        tail = _curve(traj).tail(at.s)
        x0 = path_speed * path_speed
    else:
        wp = remaining_waypoints(traj, at)
        tail = build_path(wp, np.zeros(len(wp)))  # lines, at rest at each corner
        # a line's s' is per unit of its parameter (eq. 10); the path's per rad of its length
        x0 = (path_speed * float(np.linalg.norm(traj.segments[at.segment].delta_rad))) ** 2
    return time_smooth(
        tail,
        bounds.velocity_max_rad_s,
        bounds.acceleration_max_rad_s2,
        traj.settle_s,
        arrival=bounds.arrival,
        x0=x0,
        brake_amax=bounds.brake_rad_s2,
    )
