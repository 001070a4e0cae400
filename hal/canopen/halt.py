"""The operator's stop on CANopen drives that hold the future (interpolated position mode): CiA
402's halt, controlword bit 8, with the halt option code 0x605D = HALT_ON_PATH (mk2spec.canopen):
the drives brake along the rows their buffer holds, from the row of the SYNC that carried the
bit, at the bound and to rest (mk2spec.row_buffer's halt), and hold there while it stays set. The
host's own stop rows could not do it: a record replaces the drives' rows from its tick on, and the
bus carries a few records a tick, so the first ones would leave a moving tail close ahead (an
UNDERRUN stop, a fault).

The bit goes out from the stop's first tick (`JointCommand.halt`) and stays set while the host
holds, until a motion comes and every axis says it is at rest (statusword bit 10); then it clears
and the motion's window goes to the drives whole, from where they stopped. The motion was planned
from the arm as measured: the host's own stop point may be a few tenths of a degree from the
drives' (its law is the plan's, 97% of the bound on a curve), a step that is not sent.
"""

from __future__ import annotations

from enum import Enum

from hal.base import JointCommand
from mk2spec import canopen as co


class HaltStep(Enum):
    NONE = "none"  # not halting: the tick sends its records
    BEGIN = "begin"  # the stop's first tick: the bit goes out
    HOLD = "hold"  # the bit stays set: the drives brake, or hold where they stopped
    END = "end"  # a motion, the drives at rest: the bit clears, the window goes whole


class DriveHalt:
    def __init__(self):
        self.active = False

    def clear(self) -> None:
        """The drives were set up again: no halt."""
        self.active = False

    def step(self, cmd: JointCommand, statuswords: list[int]) -> HaltStep:
        """This tick's part of the halt, from the command and the axes' latest statuswords."""
        if not cmd.halt and not self.active:
            return HaltStep.NONE
        if cmd.halt and not self.active:
            self.active = True
            return HaltStep.BEGIN
        if not cmd.halt and not cmd.is_hold and all(sw & co.SW_TARGET_REACHED for sw in statuswords):
            self.active = False
            return HaltStep.END
        return HaltStep.HOLD
