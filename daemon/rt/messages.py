"""What passes between the supervisor and the real-time process: commands one way, tick samples
and events the other. Commands and events are small frozen dataclasses (pickled); a tick sample
is one fixed-layout numpy record, written straight from its buffer (no per-tick pickling)."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Tick sample flags
HAS_STATE = 1
IN_POSITION = 2
MOVING = 4
HAS_REFERENCE = 8
AT_REST = 16  # the tick's judgement (RtController.at_rest), the one pickd reports

PHASES = ("segment", "settle", "stopping", "done")  # daemon.rt.executor.Phase values, by index


# The record's fixed header, as struct packs it (deadline .. hw_time_s of tick_dtype, no padding).
TICK_HEADER = struct.Struct("<7q2ihBBd")


def tick_dtype(dof: int) -> np.dtype:
    """One tick: when it ran, what it sent, what it read (TICK_HEADER, then the vectors)."""
    vec = ("<f8", (dof,))
    return np.dtype(
        [
            ("deadline_ns", "<i8"),
            ("wake_ns", "<i8"),
            ("work_ns", "<i8"),
            ("ticks", "<i8"),
            ("missed", "<i8"),
            ("overruns", "<i8"),
            ("dropped", "<i8"),
            ("run", "<i4"),
            ("seq", "<i4"),
            ("segment", "<i2"),
            ("phase", "u1"),
            ("flags", "u1"),
            ("hw_time_s", "<f8"),
            ("sp_q", *vec),
            ("sp_v", *vec),
            ("sp_a", *vec),
            ("hold_q", *vec),
            ("q", *vec),
            ("v", *vec),
            ("ref_q", *vec),
            ("counts", "<i8", (dof,)),
        ]
    )


@dataclass(frozen=True)
class RtSettings:
    """The motion settings the tick needs (daemon.runtime.state.MotionSettings' real-time part)."""

    period_s: float = 0.004
    arrival_tolerance_deg: float = 0.05
    settle_timeout_s: float = 2.0
    at_rest_rad_s: float = 0.01
    rest_timeout_s: float = 5.0
    overrun_warning: int = 5  # consecutive overruns that are logged (a warning, not a fault)
    gripper_timeout_s: float = 1.0  # an open or close not completed by then is a fault
    span_s: float = 0.2  # the look-ahead the tables hand a buffered drive (daemon.rt.table)


@dataclass(frozen=True)
class Init:
    """The first frame to a new real-time process."""

    profile_path: str | None
    backend: str
    hal_settings: dict[str, Any]
    rate_hz: float
    realtime_priority: int
    settings: RtSettings
    start_fault: str | None = None  # come up in FAULT with this reason
    lock_memory: bool = True
    cpu: int | None = None  # run on this CPU only (daemon.rt.cpus); None: wherever pickd runs


@dataclass(frozen=True)
class Execute:
    request_id: int
    run_id: int
    plan_id: str
    trajectory: Any  # daemon.core.timing.Trajectory
    table: Any  # daemon.rt.table.SetpointTable (None for program-mode hardware)
    # After whatever runs or is queued (a HAL whose controller queues steps): its controller starts
    # it the moment the step before it is done, with no word from the host between them.
    queued: bool = False


@dataclass(frozen=True)
class Stop:
    pass


@dataclass(frozen=True)
class HandOver:
    """The running motion goes on with `trajectory` from row `row` of its line `segment` (the same
    path timed again from that row's state: a speed change, daemon.core.retime); answered by the
    event "accepted" (started: taken, else the reason), then "handed_over" at the row."""

    request_id: int
    run_id: int
    segment: int
    row: int
    trajectory: Any
    table: Any


@dataclass(frozen=True)
class Grip:
    """Open or close the gripper (only with the arm at rest and no motion running); answered by
    the event "grip" (accepted or not), then "grip_end" with the state it ended in."""

    request_id: int
    action: str  # "open" | "close"
    queued: bool = False  # after whatever runs or is queued, as Execute.queued


@dataclass(frozen=True)
class Reset:
    request_id: int


@dataclass(frozen=True)
class Fault:
    reason: str


@dataclass(frozen=True)
class Stage:
    plan_id: str
    trajectory: Any


@dataclass(frozen=True)
class Configure:
    settings: RtSettings


@dataclass(frozen=True)
class Shutdown:
    pass


@dataclass(frozen=True)
class Event:
    name: str
    fields: dict[str, Any] = field(default_factory=dict)
    t_ns: int = 0
