"""Run bookkeeping: the plans the supervisor keeps, the run under way, its result and its record
file (opened before the tick starts the run, finished in the background once it has ended)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.core.pick import PickPlan
from daemon.core.scene import Scene
from daemon.core.wire import plan_to_dict
from daemon.rt.executor import Phase
from daemon.rt.table import SetpointTable
from daemon.runtime.record import RunRecorder
from mk2spec.robot.profile import RobotProfile


@dataclass(frozen=True)
class StoredPlan:
    plan_id: str
    plan: PickPlan
    scene_key: tuple[str, int]
    label: str
    table: SetpointTable  # every tick of the motion, at the loop's period


@dataclass
class MotionRun:
    """The supervisor's side of a run: what it records, and where the tick says it is."""

    plan: StoredPlan
    run_id: int
    recorder: RunRecorder | None
    start_ns: int
    segment: int = 0
    phase: Phase = Phase.SEGMENT
    stop_requested: bool = False
    fault: str | None = None
    requested_ns: int = 0  # when execute asked for it (start_ns: when it started)
    resumed: Any = None  # daemon.runtime.pause.Paused: this run is the rest of a paused motion
    line_start_ns: int = 0  # when the line under way started, on the tick's clock (its rows count from it)
    computed_s: float | None = None  # after a hand-over: to it as planned, then the new timing's
    handing_over: StoredPlan | None = None  # the run's plan once the tick reports the hand-over

    def __post_init__(self) -> None:
        self.requested_ns = self.requested_ns or self.start_ns

    @property
    def goal_rad(self) -> np.ndarray:
        return self.plan.plan.trajectory.waypoints_rad[-1]


@dataclass(frozen=True)
class MotionResult:
    plan_id: str
    label: str
    computed_s: float
    measured_s: float | None  # start to arrival (None when stopped or faulted before arriving)
    final_error_counts: list[int]
    outcome: str  # "done", "stopped", "fault"
    fault: str | None
    record: str | None
    segments: int
    start_latency_s: float | None = None  # from the execute request to the motion's start (program mode: the upload)
    settled_s: float | None = None  # from the arrival to the end of the run (the arm at rest)
    pauses: int = 0  # paused and resumed this often (the times are the last rest's)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def open_record(
    stored: StoredPlan,
    record_dir: Path | None,
    profile: RobotProfile,
    scene: Scene | None,
    rate_hz: float,
    now_ns=time.monotonic_ns,
) -> RunRecorder | None:
    """The run's MCAP file, with its plan, before anything moves (None: no record directory).
    With the profile (and the scene) it carries the Foxglove channels too (/tf, /scene, /log)."""
    if record_dir is None:
        return None
    name = time.strftime("%Y%m%d-%H%M%S") + f"-{stored.plan_id}.mcap"
    recorder = RunRecorder(
        Path(record_dir) / name,
        {
            "plan_id": stored.plan_id,
            "label": stored.label,
            "scene": stored.scene_key[0],
            "scene_version": stored.scene_key[1],
            "robot": profile.name,
            "loop_rate_hz": rate_hz,
        },
        profile=profile,
        scene=scene,
        now_ns=now_ns,
    )
    recorder.plan(now_ns(), {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)})
    return recorder


def result_of(run: MotionRun, ended: dict[str, Any]) -> MotionResult:
    """The result of a run from the tick's run_end event."""
    traj = run.plan.plan.trajectory
    return MotionResult(
        run.plan.plan_id,
        run.plan.label,
        traj.motion_time_s if run.computed_s is None else run.computed_s,
        ended["measured_s"],
        list(ended["final_error_counts"]),
        ended["outcome"],
        ended["fault"],
        str(run.recorder.path) if run.recorder else None,
        len(traj.segments),
        # queued: how long the controller held its start for the line (its own stamps), not the
        # time since it was asked for (that was while the steps before it ran)
        ended.get("waited_s")
        if ended.get("queued")
        else (ended["start_ns"] - run.requested_ns) * 1e-9
        if ended.get("start_ns")
        else None,
        (ended["end_ns"] - ended["arrival_ns"]) * 1e-9 if ended.get("end_ns") and ended.get("arrival_ns") else None,
        run.resumed.pauses if run.resumed is not None else 0,
    )


def close_in_background(recorder: RunRecorder, on_closed=None) -> threading.Thread:
    """Finish the file (its writer joins): not on the thread that follows the ticks."""

    def close() -> None:
        recorder.close()
        if on_closed is not None:
            on_closed(recorder.path)

    t = threading.Thread(target=close, name="mcap-close", daemon=True)
    t.start()
    return t
