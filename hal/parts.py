"""What a hardware can do, as parts it has (ros2_control's exported interfaces; python-can's
optional `BusABC` features): the real-time side asks `hw.setpoint_sink is None`,
`hw.trajectory_queue is None`, `hw.end_effector is None`, never a flag or `hasattr`.

- `SetpointSink`: the hardware takes a setpoint every tick (`Hardware.write`), and its controller
  holds up to `span_s` of the future after it (the rows of `JointCommand.ahead`, in an
  interpolation buffer that stops on their path when it runs dry; 0: the setpoint alone), and its
  link carries `rows_per_tick` of those rows to it a tick (a slow link: a full window takes ticks).
- `TrajectoryQueue`: program mode. The controller runs whole timed motions itself (the MK2 at
  9600 baud, as in the paper), and queues them, with gripper actions, behind each other: it
  starts an item the moment the one before it is done, with no word from the host. The part
  checks the lifecycle and the limits of every motion before the backend's hooks send anything.

A hardware has exactly one of the first two: a controller either follows the tick's setpoints or
runs the motions it was given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.lifecycle import Lifecycle

if TYPE_CHECKING:
    from hal.base import Hardware
    from mk2spec.motion import Motion


@dataclass(frozen=True)
class SetpointSink:
    """A controller that follows a setpoint every tick and holds up to `span_s` of the rows after it
    (its buffer's capacity: the tick hands it at most that much). `rows_per_tick`: how many rows of
    future the link puts in the buffer a tick (a record stands for the rows it spans; inf: any
    window in one write); `fill_ticks(n)`: how long a wait at rest fills n rows beyond it.
    `lag_rows`: the rows the drive makes its own later than they arrive (records are interpolated
    through the next ones: the last record's rows come with the one after it). `start_ticks`: the
    ticks a motion from rest waits beyond the fill, at rest (a drive that runs its buffer on its
    own clock without a start gate: a stall during the fill then ends before the arm moves)."""

    span_s: float = 0.0
    rows_per_tick: float = math.inf
    lag_rows: int = 0
    start_ticks: int = 0

    @property
    def takes_ahead(self) -> bool:
        return self.span_s > 0.0

    def fill_ticks(self, rows: int) -> int:
        """The ticks of a wait at rest after which the buffer holds `rows` of future beyond it: 0
        where one write carries any window; else the wait's own rows go out too, so the buffer
        gains `rows_per_tick` less the one it runs a tick (and one tick more for the record at rest
        the window's head goes on). 0 where the link carries no more than the buffer runs: no wait
        fills it."""
        gain = self.rows_per_tick - 1
        if rows <= 0 or math.isinf(gain) or gain <= 0:
            return 0
        return math.ceil((rows + self.lag_rows) / gain) + 1 + self.start_ticks


class TrajectoryQueue:
    """The program-mode part of a hardware. Every call returns at once; `Hardware.read` reports
    the progress of the motion the daemon follows (`JointState.program`). The backend implements
    `_on_run_trajectory`, `_on_queue_trajectory`, `_on_stage_trajectory`, `_on_follow_trajectory`,
    `_on_drop_queued` and `_on_stop_trajectory`; this part calls them only after its checks."""

    def __init__(self, hw: Hardware):
        self._hw = hw

    def run(self, trajectory: Motion, arrival_tolerance_rad: float, key: str | None = None) -> None:
        """Hand the timed motion to the controller, which runs it on its own; LimitViolation
        (nothing sent) when a waypoint or a segment's peak velocity or acceleration breaks the
        profile. `key`: the one it was staged under, if any."""
        hw = self._checked(trajectory)
        hw._guarded(hw._on_run_trajectory, trajectory, arrival_tolerance_rad, key)

    def queue(self, trajectory: Motion, arrival_tolerance_rad: float, key: str | None = None) -> None:
        """Behind everything queued on the controller, which starts it the moment the item
        before it is done; read() reports on it once `follow(key)` says so. Same checks as run."""
        hw = self._checked(trajectory)
        hw._guarded(hw._on_queue_trajectory, trajectory, arrival_tolerance_rad, key)

    def stage(self, key: str, trajectory: Motion) -> None:
        """Send a planned motion's points ahead (while another runs), so that run(..., key) only
        has to start it. Same checks as run."""
        hw = self._checked(trajectory)
        hw._guarded(hw._on_stage_trajectory, key, trajectory)

    def follow(self, key: str) -> None:
        """A queued motion is the daemon's current one now: read() reports its progress."""
        self._hw._guarded(self._hw._on_follow_trajectory, key)

    def drop_queued(self) -> None:
        """The controller dropped what was queued (a close that ended empty halts its queue)."""
        self._hw._guarded(self._hw._on_drop_queued)

    def stop(self) -> None:
        """The controller stops along the current line and drops the rest of its queue."""
        hw = self._hw
        hw._require(Lifecycle.ACTIVE, Lifecycle.ERROR)
        hw._guarded(hw._on_stop_trajectory)

    def _checked(self, trajectory: Motion) -> Hardware:
        hw = self._hw
        hw._require(Lifecycle.ACTIVE)
        hw.check_motion(trajectory)
        return hw
