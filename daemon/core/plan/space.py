"""The joint space the planner works in: a box of joint limits and a time-like metric."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JointSpace:
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    # Metric weight per joint, s/rad: 1/vmax for joints that can collide, 0 for joints that cannot
    # (a joint whose motion moves no capsule, like the MK2's gripper roll).
    weight_s_rad: np.ndarray

    @property
    def dof(self) -> int:
        return int(self.lower_rad.shape[0])

    @property
    def free_joints(self) -> np.ndarray:
        """Mask of joints that never change any collision distance."""
        return self.weight_s_rad == 0

    def sample(self, rng: np.random.Generator, like: np.ndarray | None = None) -> np.ndarray:
        """A uniform configuration in the box; free joints copied from `like` when given."""
        q = rng.uniform(self.lower_rad, self.upper_rad)
        if like is not None:
            q[self.free_joints] = like[self.free_joints]
        return q

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Weighted max-norm (s): roughly the cruise time of the slowest joint. b may be (n, dof)."""
        return np.max(np.abs(np.asarray(b) - np.asarray(a)) * self.weight_s_rad, axis=-1)

    @classmethod
    def for_robot(cls, lower_rad, upper_rad, velocity_max_rad_s, rho) -> JointSpace:
        """Weights 1/vmax, zero for joints with no displacement radius in any constraint."""
        moves_something = np.any(np.asarray(rho) > 0, axis=0)
        weight = np.where(moves_something, 1.0 / np.asarray(velocity_max_rad_s, dtype=float), 0.0)
        return cls(np.asarray(lower_rad, dtype=float), np.asarray(upper_rad, dtype=float), weight)
