"""Errors that reach users: each names the field, the value and the limit it broke."""

from __future__ import annotations


class PickdError(Exception):
    """Base of every error pickd reports to a user (CLI exit code 2 unless stated)."""

    exit_code = 2


class InputError(PickdError):
    """Bad input: a malformed file, a value out of range, an unknown key."""


class UnreachableError(InputError):
    """A Cartesian target the arm cannot reach (the reason says why)."""


class InvalidConfigurationError(InputError):
    """A start or goal configuration outside the joint limits or in collision."""


class NoPathError(PickdError):
    """The planner found no collision-free path within its budget."""

    exit_code = 3
