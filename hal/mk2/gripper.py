"""The MK2 controller's gripper output as the HAL's end effector."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hal.end_effector import EndEffector, GripperState

if TYPE_CHECKING:
    from hal.mk2.driver import Mk2SerialHardware


class Mk2Gripper(EndEffector):
    """The MK2 controller's gripper output: a G frame in stream mode, OPEN / CLOSE in program
    mode; its state (the `gg` field) comes in every state frame and poll answer."""

    def __init__(self, hal: Mk2SerialHardware):
        self._hal = hal

    def open(self) -> None:
        self._hal._gripper_command(False)

    def close(self) -> None:
        self._hal._gripper_command(True)

    def queue(self, close: bool) -> None:
        self._hal._gripper_command(close, queued=True)

    def read(self) -> GripperState:
        state = GripperState.from_code(self._hal._gripper_code())
        self.fault_reason = "GRIPPER" if state == GripperState.FAULT else None
        return state
