"""The gripper on the CAN bus (node 6): a CiA 402 finger drive in profile position mode behind the
end-effector interface.

open() / close() set the target (the finger opening, um: fully open, or 0) and raise controlword
bit 4 (new set-point, with bit 5: change immediately); they only change what the next SYNC's RPDO
carries, so they never wait. The drive acknowledges with statusword bit 12, after which bit 4 goes
down again (the profile-position handshake); bit 10 (target reached) says the fingers came to
rest. A close that ends with the fingers apart (position actual above mk2spec.canopen's
EMPTY_BELOW_UM) closed on an object: HOLDING; closed fully: EMPTY. The drive in FAULT (its EMCY
names the cause) is the state FAULT.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hal.end_effector import EndEffector, GripperState
from mk2spec import canopen as co

if TYPE_CHECKING:
    from hal.canopen.driver import CanopenHardware

_COMMAND = co.CW_ENABLE_OPERATION | co.CW_NEW_SET_POINT | co.CW_CHANGE_IMMEDIATELY


class CanopenGripper(EndEffector):
    def __init__(self, hal: CanopenHardware):
        self._hal = hal
        self._command: str | None = None  # "open" | "close": the last one given
        self._edge_pending = False  # a new set-point still to be raised (bit 4 must fall first)
        self._acknowledged = False

    def reset_targets(self) -> None:
        """After set-up: hold the fingers where they are, no command in flight."""
        node = self._hal.gripper_node
        node.node.rpdo[1][co.TARGET_POSITION].raw = node.position
        self._command, self._edge_pending, self._acknowledged = None, False, False

    def _give(self, command: str) -> None:
        node = self._hal.gripper_node
        node.node.rpdo[1][co.TARGET_POSITION].raw = co.FINGERS_OPEN_UM if command == "open" else co.FINGERS_CLOSED_UM
        self._command, self._edge_pending, self._acknowledged = command, True, False

    def open(self) -> None:
        self._give("open")

    def close(self) -> None:
        self._give("close")

    def before_sync(self) -> None:
        """From the tick, before the RPDOs go out: the handshake's controlword."""
        node = self._hal.gripper_node
        rpdo = node.node.rpdo[1]
        raised = rpdo[co.CONTROLWORD].raw & co.CW_NEW_SET_POINT
        sw = node.statusword
        if self._edge_pending:
            if raised:  # the last command's bit 4 is still up: it must fall first, for an edge
                rpdo[co.CONTROLWORD].raw = co.CW_ENABLE_OPERATION
            else:
                rpdo[co.CONTROLWORD].raw = _COMMAND
                self._edge_pending = False
        elif raised and sw & co.SW_SET_POINT_ACK:
            self._acknowledged = True
            rpdo[co.CONTROLWORD].raw = co.CW_ENABLE_OPERATION
        elif not raised:
            rpdo[co.CONTROLWORD].raw = co.CW_ENABLE_OPERATION

    def read(self) -> GripperState:
        node = self._hal.gripper_node
        sw, opening = node.statusword, node.position
        state = co.state_of(sw)
        if state == "FAULT":
            self.fault_reason = "GRIPPER"
            return GripperState.FAULT
        self.fault_reason = None
        if self._command is not None and (self._edge_pending or not self._acknowledged):
            return GripperState.CLOSING if self._command == "close" else GripperState.OPENING
        if not sw & co.SW_TARGET_REACHED:
            return GripperState.OPENING if self._command == "open" else GripperState.CLOSING
        if self._command == "open" or (self._command is None and opening >= co.FINGERS_OPEN_UM - co.EMPTY_BELOW_UM):
            return GripperState.OPEN
        return GripperState.HOLDING if opening > co.EMPTY_BELOW_UM else GripperState.EMPTY
