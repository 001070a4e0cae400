"""What the tick decides, as types: a run's and a gripper action's outcomes, and why a command is
refused. They travel in the real-time events (a StrEnum pickles as itself and compares equal to
its value), so nothing above the tick parses a message to learn what happened."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class RunOutcome(StrEnum):
    DONE = "done"  # at the goal, within the arrival band (measured time)
    STOPPED = "stopped"  # stopped on the operator's word, at rest on the path
    FAULT = "fault"  # a protective stop, at rest on the path
    DROPPED = "dropped"  # queued behind a step that did not end well: never ran


class GripOutcome(StrEnum):
    HOLDING = "holding"  # closed on an object
    EMPTY = "empty"  # closed on nothing
    OPEN = "open"
    FAULT = "fault"
    TIMEOUT = "timeout"  # no completion within cycle.gripper_timeout_s (a protective stop)
    DROPPED = "dropped"  # queued behind a step that did not end well: never ran


class Refusal(StrEnum):
    """Why the tick refused a command (the `code` of an `accepted`, `grip` or `reset` event)."""

    IN_FAULT = "in_fault"
    MOTION_RUNNING = "motion_running"
    MOTION_STOPPING = "motion_stopping"
    RECOVERING = "recovering"
    GRIPPER_BUSY = "gripper_busy"
    STEPS_QUEUED = "steps_queued"
    TABLE_PERIOD = "table_period"  # a setpoint table sampled at another period than the loop's
    NO_QUEUE = "no_queue"  # the hardware has no trajectory queue
    NO_GRIPPER = "no_gripper"
    UNKNOWN_ACTION = "unknown_action"
    HARDWARE_STATE = "hardware_state"  # the hardware is not ACTIVE
    NOT_AT_REST = "not_at_rest"
    RESET_UNDER_WAY = "reset_under_way"
    NOT_CLEARED = "not_cleared"  # the controller did not clear its fault
    HARDWARE = "hardware"  # the HAL refused it (a limit, the link)


@dataclass(frozen=True)
class Refused:
    code: Refusal
    reason: str  # for people: names what is in the way


def answer_fields(refused: Refused | None) -> dict:
    """An answering event's verdict fields: `reason` and `code`, None when it was taken."""
    return {"reason": None, "code": None} if refused is None else {"reason": refused.reason, "code": refused.code}
