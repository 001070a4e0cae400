"""The hardware's lifecycle (ros2_control's) and the errors it raises."""

from __future__ import annotations

from enum import StrEnum


class Lifecycle(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"
    FINALIZED = "finalized"


class HardwareError(Exception):
    """The hardware failed (link lost, controller fault); the motion must stop."""


class LimitViolation(HardwareError):
    """A command broke a joint limit; it was not sent."""


class LifecycleError(HardwareError):
    """An operation was called in the wrong lifecycle state."""
