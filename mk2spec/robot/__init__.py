"""The robot as data (profile) and its kinematics (forward, inverse, displacement bounds)."""

from mk2spec.robot.profile import (
    Capsule,
    RobotProfile,
    default_profile,
    load_profile,
)

__all__ = ["Capsule", "RobotProfile", "default_profile", "load_profile"]
