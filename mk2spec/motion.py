"""The shape of a timed motion, as every side reads it: the planner's core makes motions (the
paper's straight lines with a stop at each via point, `daemon.core.timing.Trajectory`, or one
smooth path through them, `daemon.core.smooth.SmoothTrajectory`); the real-time side samples them
into setpoint tables, the HAL checks their peaks against the profile and a program-mode driver
turns their segments into a controller's points. None of those asks which type it holds: they
read this protocol, and branch on `kind` where the two really differ (a smooth motion's stop on
its curve, its blends)."""

from __future__ import annotations

from enum import StrEnum
from typing import Protocol

import numpy as np


class MotionKind(StrEnum):
    STOPS = "stops"  # the paper's: straight lines, at rest at every via point (eqs. 11-23)
    SMOOTH = "smooth"  # one motion through the via points, their corners blended


class MotionSegment(Protocol):
    """One timed piece of a motion: a straight line (eq. 10) or the whole smooth path."""

    start_rad: np.ndarray
    end_rad: np.ndarray
    delta_rad: np.ndarray
    duration_s: float
    lower_bound_s: float
    peak_velocity_rad_s: np.ndarray  # per joint, over the segment
    peak_acceleration_rad_s2: np.ndarray

    def sample_q(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q, q', q'' (k, dof) at times t from the segment's start, and its path parameter s, s'."""
        ...


class Motion(Protocol):
    """A timed motion: its segments run one after another, with `settle_s` at every stop."""

    kind: MotionKind
    waypoints_rad: np.ndarray  # (n, dof): the planner's polygon (start, via points, goal)
    segments: tuple[MotionSegment, ...]
    settle_s: float
    start_times_s: np.ndarray

    @property
    def motion_time_s(self) -> float: ...

    @property
    def stops(self) -> tuple[int, ...]:
        """The via points (indices into waypoints_rad) where the arm comes to rest."""
        ...

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
