"""The supervisor's states, its refusals and its settings (plain values, shared by its parts)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from daemon.rt import messages as m
from daemon.rt.outcomes import Refusal
from daemon.rt.table import SPAN_S
from mk2spec.errors import PickdError


class State(StrEnum):
    IDLE = "IDLE"
    PLANNING = "PLANNING"
    MOVING = "MOVING"
    STOPPING = "STOPPING"
    PAUSED = "PAUSED"  # at rest on a motion's path, its rest kept for `resume` (daemon/runtime/pause.py)
    FAULT = "FAULT"


class RequestError(PickdError):
    """A request the supervisor refuses now (busy, fault, stale plan); `code` for the API."""

    def __init__(self, code: str, message: str, refusal: Refusal | None = None):
        super().__init__(message)
        self.code = code
        self.refusal = refusal  # the tick's own code, where the tick refused it


@dataclass(frozen=True)
class MotionSettings:
    arrival_tolerance_deg: float = 0.05
    settle_timeout_s: float = 2.0
    start_tolerance_deg: float = 0.05
    record_dir: Path | None = None
    at_rest_rad_s: float = 0.01
    rest_timeout_s: float = 5.0  # a run whose arm does not come to rest ends anyway (logged)
    rate_hz: float = 250.0  # the loop's: the setpoint tables' period
    span_s: float = SPAN_S  # the host stall the tables' look-ahead rides through
    overrun_warning: int = 5  # consecutive overruns that are logged
    gripper_timeout_s: float = 1.0  # an open or close not done by then: protective stop

    def realtime(self) -> m.RtSettings:
        return m.RtSettings(
            1.0 / self.rate_hz,
            self.arrival_tolerance_deg,
            self.settle_timeout_s,
            self.at_rest_rad_s,
            self.rest_timeout_s,
            self.overrun_warning,
            self.gripper_timeout_s,
            self.span_s,
        )


# The HAL's status until the real-time process reports it.
HAL_NOT_REPORTED = {
    "backend": None,
    "lifecycle": "unconfigured",
    "error": None,
    "link": None,
    "streams": True,
    "queues": False,
    "holds_future": False,
}
