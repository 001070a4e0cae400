"""The MK2 link's own error: a command the controller refused."""

from __future__ import annotations

from hal.base import HardwareError
from mk2spec import protocol as wire


class ControllerRefused(HardwareError):
    """The controller answered a command '*** ...': it was not taken; `refusal` says what kind."""

    def __init__(self, message: str, refusal: wire.Refusal):
        super().__init__(message)
        self.refusal = refusal
