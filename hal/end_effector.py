"""The end-effector interface beside the arm: a gripper that opens and closes, and says whether
it closed on something.

Small on purpose, so that a serial controller's gripper output, a simulated gripper and a CANopen
gripper node all fit it: `open()` and `close()` start a movement and return at once (they are
called from the tick: they never wait for the fingers or for a reply), `read()` returns the
state the backend last heard. Timeouts are the caller's (the real-time controller gives each
movement `gripper_timeout_s`); a fault is a state, with its reason in `fault_reason`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import StrEnum


class GripperState(StrEnum):
    OPEN = "open"
    CLOSING = "closing"
    HOLDING = "holding"  # closed on an object
    EMPTY = "empty"  # closed on nothing: a missed grasp, or the object slipped out
    OPENING = "opening"
    FAULT = "fault"

    @classmethod
    def from_code(cls, code: int) -> GripperState:
        """The wire code (mk2spec.gripper: the index in this order); an unknown one is a fault.
        Read every tick: a lookup in a tuple made once."""
        return _BY_CODE[code] if 0 <= code < len(_BY_CODE) else cls.FAULT


_BY_CODE = tuple(GripperState)


# What each command ends in: the states that complete it.
COMPLETES = {"close": (GripperState.HOLDING, GripperState.EMPTY), "open": (GripperState.OPEN,)}


class EndEffector(ABC):
    fault_reason: str | None = None
    # Where the backend knows them (the hardware's own stamps, on the daemon's clock): when the
    # gripper began its last movement and when it entered its current state. A slow link
    # (program mode's polls) reports a state late; these say when it really happened.
    moved_ns: int | None = None
    changed_ns: int | None = None

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def read(self) -> GripperState: ...

    def queue(self, close: bool) -> None:
        """Close or open after everything queued on the arm's controller (a controller that
        queues steps, Hardware.trajectory_queue): it starts there with no word from the host."""
        raise NotImplementedError(f"{type(self).__name__}: no queue of its own")
