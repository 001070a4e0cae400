"""A new goal without stopping (issue #32): a plan that begins where a running motion will be at
its hand-over, moving as it moves there, certified whole, and timed from that state.

The running motion at its hand-over point `here` moves along the unit tangent `d` at path speed
sqrt(x0). The new path leaves along that tangent: a straight run `here -> c = here + L d` (the
motion's own direction, so the velocity is continuous), then the planner's path from `c` to the
new goal (Ariadne's Clew and its post-processing, as any plan, from `c` at rest), with the corner
at `c` and every via point blended where the blend certifies (daemon.core.smooth.blend_corners:
the certified curve check, halved until it passes). The straight run is certified like any line.
The whole is timed in minimum time from x0 (TOPP-RA from a moving start, braking at the joints'
own bounds where the override is slower: daemon.core.topp) and re-certified with python-fcl, as
every returned path is. A corner whose blend never certifies keeps the arm's stop there (the
plan's notes say so): the motion stays certified, it just does not flow there.

`L` is at least twice the arm's stop along the tangent at the joints' bounds (the corner may need
it at rest, and its blend may take half the run), and 0.3 s of its travel (up to 0.3 rad) where
that is longer, so the blend has room to turn; a run the scene blocks is shortened towards the
stop's length until it is free.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from daemon.core.line_validator import Curve
from daemon.core.pick import PickPlan, PickPlanner, Target
from daemon.core.retime import Bounds
from daemon.core.smooth import blend_corners, time_smooth
from mk2spec.errors import NoPathError

RUN_TIME_S = 0.3  # the straight run: this long at the hand-over's speed
RUN_MIN_RAD, RUN_MAX_RAD = 0.02, 0.3
_HALVINGS = 4


def straight_run(planner: PickPlanner, here: np.ndarray, tangent: np.ndarray, x0: float, brake_rad_s2) -> np.ndarray:
    """The end `c` of the free straight run along the tangent from `here`: long enough for the arm
    to stop on its first half at the joints' bounds (eq. 23's path acceleration along the tangent:
    the corner after it may need the arm at rest, its blend may take the other half), and 0.3 s
    of its travel where that is longer; shortened towards the stop's length where the scene or
    the joint range cut it (NoPathError below it)."""
    d = np.abs(tangent)
    path_accel = float(np.min(np.divide(brake_rad_s2, d, out=np.full_like(d, np.inf), where=d > 1e-12)))
    # twice the stop: the corner's blend may take the half of the run nearest the corner
    stop = 2.0 * (1.05 * max(x0, 0.0) / (2.0 * path_accel) + RUN_MIN_RAD)
    length = max(stop, min(RUN_TIME_S * np.sqrt(max(x0, 0.0)), RUN_MAX_RAD))
    p = planner.profile
    for _ in range(_HALVINGS + 1):
        c = here + tangent * length
        inside = bool(np.all(c >= p.position_min_rad) and np.all(c <= p.position_max_rad))
        if inside and planner.validator.is_free(here, c):
            return c
        if length <= stop:
            break
        length = max(0.5 * length, stop)
    raise NoPathError(
        f"hand-over: the motion's own direction from the hand-over point is blocked or leaves the joint range "
        f"within the {stop:.3f} rad the arm needs to stop on it"
    )


def plan_handover(
    planner: PickPlanner,
    here: np.ndarray,
    tangent: np.ndarray,
    x0: float,
    target: Target,
    bounds: Bounds,
    seed: int = 0,
) -> PickPlan:
    """The new motion from the hand-over state (here, moving along `tangent` at s'^2 = x0) to
    `target`, certified and timed; raises NoPathError (and the planner's InputError,
    InvalidConfigurationError) like any plan."""
    t0 = time.perf_counter()
    here = np.asarray(here, dtype=float)
    d = np.asarray(tangent, dtype=float)
    d = d / max(float(np.linalg.norm(d)), 1e-300)
    c = straight_run(planner, here, d, x0, bounds.brake_rad_s2)
    onward = planner.plan(c, target, seed, motion="smooth")
    polygon = np.vstack([here, onward.trajectory.waypoints_rad])
    blended = blend_corners(polygon, lambda piece: planner.validator.curve_is_free(Curve.of_piece(piece)))
    t1 = time.perf_counter()
    traj = time_smooth(
        blended,
        bounds.velocity_max_rad_s,
        bounds.acceleration_max_rad_s2,
        planner.profile.settle_time_s,
        arrival=bounds.arrival,
        x0=x0,
        brake_amax=bounds.brake_rad_s2,
    )
    planner._recertify(traj)  # python-fcl, as every returned path
    notes = list(onward.notes)
    if blended.stops:
        notes.append(
            f"hand-over: no blend certified at via point(s) {', '.join(str(k + 1) for k in blended.stops)}: "
            "the arm stops there"
        )
    return replace(
        onward,
        start_rad=here,
        trajectory=traj,
        planning_time_s=t1 - t0,
        timing_time_s=time.perf_counter() - t1,
        notes=tuple(notes),
        motion="smooth",
    )
