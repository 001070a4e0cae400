"""The hardware interface every backend implements, in the spirit of ros2_control.

Lifecycle: UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE (read/write every tick)
--deactivate--> INACTIVE; any failure --> ERROR, where the hardware is left stopped (holding, or
servo off) until `recover`. Everything above the HAL talks to this interface only.

What a backend can do are parts it has (hal/parts.py): most have a `setpoint_sink` and take a
setpoint every tick (`write`); a program-mode backend (the MK2 at 9600 baud) has a
`trajectory_queue` instead and takes whole timed motions (`trajectory_queue.run`), its
controller interpolates and stops at each via point, and `read` reports its progress
(JointState.program). A gripper is the `end_effector` part.

Limits are enforced here, where setpoints leave the daemon: a command outside the joint limits,
with a velocity feed-forward above the profile's, or implying (from the previous command) a
velocity above the profile's is refused with LimitViolation, never clipped; so is a trajectory
with a waypoint outside the limits or a segment whose peak velocity or acceleration exceeds them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# The lifecycle and its errors, re-exported: the backends import them from here with the rest.
from hal.lifecycle import HardwareError as HardwareError
from hal.lifecycle import Lifecycle as Lifecycle
from hal.lifecycle import LifecycleError as LifecycleError
from hal.lifecycle import LimitViolation as LimitViolation
from hal.parts import SetpointSink, TrajectoryQueue
from mk2spec.motion import Motion
from mk2spec.robot.profile import RobotProfile


@dataclass(frozen=True)
class JointCommand:
    """Joint position setpoints (rad) with velocity (rad/s) and acceleration (rad/s^2) feed-forward."""

    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    stamp_ns: int  # the daemon's monotonic clock when the command was made
    # The setpoints that follow, ahead_step_ns apart (row j at stamp_ns + (j + 1) * ahead_step_ns),
    # each [q, q', q''] (daemon.rt.table): a backend with a buffer sends them; checked like the rest
    ahead: np.ndarray | None = None
    ahead_step_ns: int = 0
    # The host is stopping the motion (daemon.rt.executor's stop): a backend whose controller holds
    # the future (a buffer) asks it to brake along the rows it holds, to rest, with no fault (CiA
    # 402's halt), and sends no rows meanwhile; the setpoint is the host's own stop, its reference.
    # A backend that follows every setpoint follows it.
    halt: bool = False

    @property
    def is_hold(self) -> bool:
        """A setpoint alone at rest: the controller holds (after a halt: where it stopped)."""
        return (self.ahead is None or not len(self.ahead)) and not np.any(self.velocity_rad_s)


@dataclass(frozen=True)
class ProgramProgress:
    """Where a program-mode controller is in the trajectory it was given (daemon clock)."""

    segment: int  # 0-based: the segment running, or the last one started
    started_ns: int | None  # when the controller started the first segment
    arrived_ns: int | None  # when the arm arrived at the goal (within the arrival band, and stayed)
    finished: bool  # at rest at the goal, or at rest after an abort
    uploading: bool  # the trajectory is still being sent
    waited_s: float | None = None  # queued: how long the controller held its start for the line


@dataclass(frozen=True)
class JointState:
    stamp_ns: int  # the daemon's clock at the read
    hardware_time_s: float  # the controller's own clock
    position_rad: np.ndarray  # from the encoders
    velocity_rad_s: np.ndarray
    counts: np.ndarray  # encoder counts, link side
    in_position: bool  # every joint within the in-position band of its setpoint, at rest
    moving: bool
    faults: tuple[str, ...] = ()  # the controller's own fault codes (watchdog, ...)
    # The setpoint this measurement answers, when the link delays states behind the setpoints
    # (a serial controller); None: the command just written.
    reference_rad: np.ndarray | None = None
    program: ProgramProgress | None = None  # program-mode backends only
    # When the hardware sampled this state, on the daemon's clock (None: not known, take stamp_ns),
    # and the states it sampled before it (a backend's recent ones, oldest first, as (sampled_ns,
    # positions)): a tick that woke late still sees when the arm came into its band
    # (daemon/rt/runs.py).
    sampled_ns: int | None = None
    earlier: Sequence[tuple[int, Sequence[float]]] = ()


@dataclass
class LimitGuard:
    """Checks every command against the profile before it leaves the daemon."""

    profile: RobotProfile
    velocity_slack: float = 1.02  # rounding between samples of a bound-hitting profile
    position_slack_rad: float = 1e-9
    _last: JointCommand | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        p = self.profile
        self._lo = (p.position_min_rad - self.position_slack_rad).tolist()
        self._hi = (p.position_max_rad + self.position_slack_rad).tolist()
        self._vmax = (p.velocity_max_rad_s * self.velocity_slack).tolist()
        self._last_q: list[float] | None = None
        # The look-ahead's bounds, a row [q, q', q''] at a time (q'' is bounded by the plan's check)
        n = p.dof
        self._row_lo = np.concatenate((self._lo, -np.array(self._vmax), np.full(n, -np.inf)))
        self._row_hi = np.concatenate((self._hi, self._vmax, np.full(n, np.inf)))
        self._vmax_np = np.array(self._vmax)

    def check(self, cmd: JointCommand) -> None:
        """Refuse (LimitViolation, nothing sent) a command outside the profile. The test that passes
        runs in every tick: five joints compared as plain floats (numpy's per-call overhead is
        larger than the work here); only a failing command is taken apart for its message."""
        q = np.asarray(cmd.position_rad, dtype=float).tolist()
        v = np.asarray(cmd.velocity_rad_s, dtype=float).tolist()
        lo, hi, vmax, n = self._lo, self._hi, self._vmax, len(self._lo)
        last, last_q = self._last, self._last_q
        ok = type(q) is list and len(q) == n and type(v) is list and len(v) == n
        if ok:
            # From a halt no jump is implied: the drive braked along its own rows and holds where it
            # came to rest (the host's position then was its own estimate, never sent as a setpoint)
            taken = last is not None and not last.halt
            dt = (cmd.stamp_ns - last.stamp_ns) * 1e-9 if taken and cmd.stamp_ns > last.stamp_ns else 0.0
            for i in range(n):
                # a NaN fails every comparison, so it fails here too
                if not (lo[i] <= q[i] <= hi[i] and -vmax[i] <= v[i] <= vmax[i]) or (
                    dt and not abs(q[i] - last_q[i]) <= vmax[i] * dt
                ):
                    ok = False
                    break
        if not ok:
            self._explain(cmd)
        if cmd.ahead is not None and len(cmd.ahead):
            self._check_ahead(cmd)
        self._last, self._last_q = cmd, q

    def _check_ahead(self, cmd: JointCommand) -> None:
        """The look-ahead rows: each within the bounds, none implying (from the row before it, the
        first from the command itself) a velocity above the profile's. Vectorised: ~5 us a tick."""
        rows = cmd.ahead
        n = self.profile.dof
        if rows.ndim != 2 or rows.shape[1] != 3 * n or not cmd.ahead_step_ns > 0:
            raise LimitViolation(f"setpoint look-ahead: expected rows of {3 * n} values a positive step apart")
        inside = (rows >= self._row_lo) & (rows <= self._row_hi)  # NaN: False
        q = rows[:, :n]
        steps = np.abs(np.diff(q, axis=0, prepend=np.asarray(cmd.position_rad, dtype=float)[None, :]))
        slow = steps <= self._vmax_np * (cmd.ahead_step_ns * 1e-9)
        if inside.all() and slow.all():
            return
        outside = np.argwhere(~inside)
        if not len(outside):
            j, i = (int(v) for v in np.argwhere(~slow)[0])
            what = f"jumps {math.degrees(steps[j, i]):.3f} deg in {cmd.ahead_step_ns * 1e-6:.1f} ms"
        else:
            j, col = (int(v) for v in outside[0])
            i = col % n
            p = self.profile
            if col < n:
                what = (
                    f"position {math.degrees(rows[j, col]):.3f} deg is outside "
                    f"[{math.degrees(p.position_min_rad[i]):.1f}, {math.degrees(p.position_max_rad[i]):.1f}] deg"
                )
            else:
                what = (
                    f"velocity {math.degrees(rows[j, col]):.2f} deg/s exceeds "
                    f"{math.degrees(p.velocity_max_rad_s[i]):.1f} deg/s"
                )
        raise LimitViolation(
            f"setpoint look-ahead row {j + 1} (+{(j + 1) * cmd.ahead_step_ns * 1e-6:.0f} ms): joint {i + 1} {what}"
        )

    @property
    def last_checked_q(self) -> list[float]:
        """The positions of the command check() passed last, as floats (the backend's encoder
        takes them from here instead of converting the array again)."""
        return self._last_q

    def _explain(self, cmd: JointCommand) -> None:
        p = self.profile
        q = np.asarray(cmd.position_rad, dtype=float)
        v = np.asarray(cmd.velocity_rad_s, dtype=float)
        if q.shape != (p.dof,) or v.shape != (p.dof,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise LimitViolation(f"setpoint: expected {p.dof} finite positions and velocities")
        problems = p.limit_violations(q, "setpoint", self.position_slack_rad)
        if problems:
            raise LimitViolation(problems[0])
        for i in range(p.dof):
            if abs(v[i]) > self._vmax[i]:
                raise LimitViolation(
                    f"setpoint joint {i + 1} velocity {math.degrees(v[i]):.2f} deg/s exceeds "
                    f"{math.degrees(p.velocity_max_rad_s[i]):.1f} deg/s"
                )
        last = self._last
        dt = (cmd.stamp_ns - last.stamp_ns) * 1e-9
        implied = np.abs(q - last.position_rad) / dt
        i = int(np.nonzero(implied > np.array(self._vmax))[0][0])
        raise LimitViolation(
            f"setpoint joint {i + 1} jumps {math.degrees(q[i] - last.position_rad[i]):.3f} deg in "
            f"{dt * 1000:.1f} ms ({math.degrees(implied[i]):.1f} deg/s, limit "
            f"{math.degrees(p.velocity_max_rad_s[i]):.1f} deg/s)"
        )

    def reset(self) -> None:
        self._last, self._last_q = None, None


class Hardware(ABC):
    """A hardware component. Subclasses implement the `_on_*` hooks; the public methods keep
    the lifecycle and the limits. Its parts (hal/parts.py) say what it can do."""

    backend = "abstract"
    setpoint_sink: SetpointSink | None = SetpointSink()  # None: a program-mode controller
    trajectory_queue: TrajectoryQueue | None = None  # program mode: the controller runs whole motions
    end_effector = None  # hal.end_effector.EndEffector where the backend drives a gripper
    on_event = None  # the real-time side's callable(event, level=..., **fields), for the link's own threads

    def __init__(self, profile: RobotProfile):
        self.profile = profile
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.guard = LimitGuard(profile)
        self.expected_arrival_tolerance_rad: float | None = None  # expect_arrival_tolerance
        self.error_reason: str | None = None

    def _require(self, *states: Lifecycle) -> None:
        if self.lifecycle not in states:
            raise LifecycleError(
                f"{self.backend}: not allowed in state {self.lifecycle.value} "
                f"(needs {', '.join(s.value for s in states)})"
            )

    def configure(self) -> None:
        self._require(Lifecycle.UNCONFIGURED)
        self._guarded(self._on_configure)
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        self._require(Lifecycle.INACTIVE)
        self._guarded(self._on_activate)
        self.guard.reset()
        self.lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        self._require(Lifecycle.ACTIVE, Lifecycle.ERROR)
        self._on_deactivate()
        self.lifecycle = Lifecycle.INACTIVE

    def shutdown(self) -> None:
        if self.lifecycle == Lifecycle.ACTIVE:
            self.deactivate()
        if self.lifecycle != Lifecycle.FINALIZED:
            self._on_shutdown()
        self.lifecycle = Lifecycle.FINALIZED

    def read(self, now_ns: int) -> JointState:
        self._require(Lifecycle.ACTIVE, Lifecycle.ERROR)
        return self._guarded(self._on_read, now_ns)

    def write(self, cmd: JointCommand) -> None:
        """Send one command; LimitViolation (nothing sent) when it breaks a limit."""
        self._require(Lifecycle.ACTIVE)
        self.guard.check(cmd)
        self._guarded(self._on_write, cmd)

    def stats(self) -> dict | None:
        """The link's counters (what happened, by kind), where the backend has a link."""
        return None

    def expect_arrival_tolerance(self, arrival_tolerance_rad: float) -> None:
        """The band the daemon's motions will end in (a run's `arrival_tolerance_rad`), told
        ahead: a controller that keeps a band can have it set while the line is idle. A hint:
        each run still carries its own. Streaming backends and controllers without a band only
        keep it."""
        self.expected_arrival_tolerance_rad = float(arrival_tolerance_rad)

    def check_motion(self, trajectory: Motion) -> None:
        """LimitViolation when a waypoint, or a segment's peak velocity or acceleration, breaks
        the profile (a motion handed over whole is checked whole, before anything is sent)."""
        p = self.profile
        for k, q in enumerate(trajectory.waypoints_rad):
            problems = p.limit_violations(q, f"waypoint {k + 1}", self.guard.position_slack_rad)
            if problems:
                raise LimitViolation(problems[0])
        for k, seg in enumerate(trajectory.segments):
            v, a = np.asarray(seg.peak_velocity_rad_s), np.asarray(seg.peak_acceleration_rad_s2)
            for i in range(p.dof):
                if (
                    v[i] > p.velocity_max_rad_s[i] * self.guard.velocity_slack
                    or a[i] > p.acceleration_max_rad_s2[i] * self.guard.velocity_slack
                ):
                    raise LimitViolation(
                        f"segment {k + 1} joint {i + 1} needs {math.degrees(v[i]):.1f} deg/s and "
                        f"{math.degrees(a[i]):.0f} deg/s^2 (limits {math.degrees(p.velocity_max_rad_s[i]):.1f}, "
                        f"{math.degrees(p.acceleration_max_rad_s2[i]):.0f})"
                    )

    def on_error(self, reason: str) -> None:
        """Leave the hardware stopped (the error path of the lifecycle)."""
        self.error_reason = reason
        try:
            self._on_error(reason)
        finally:
            self.lifecycle = Lifecycle.ERROR

    def recover(self) -> bool:
        """From ERROR back to ACTIVE, when the hardware agrees (at rest, link up)."""
        self._require(Lifecycle.ERROR, Lifecycle.ACTIVE)
        if not self._on_recover():
            return False
        self.guard.reset()
        self.error_reason = None
        self.lifecycle = Lifecycle.ACTIVE
        return True

    def _guarded(self, fn, *args):
        try:
            return fn(*args)
        except HardwareError:
            raise
        except Exception as exc:  # a backend's own failure is a hardware error
            raise HardwareError(f"{self.backend}: {type(exc).__name__}: {exc}") from exc

    # --- backend hooks -------------------------------------------------------------------------
    @abstractmethod
    def _on_configure(self) -> None: ...

    @abstractmethod
    def _on_activate(self) -> None: ...

    @abstractmethod
    def _on_deactivate(self) -> None: ...

    @abstractmethod
    def _on_read(self, now_ns: int) -> JointState: ...

    @abstractmethod
    def _on_write(self, cmd: JointCommand) -> None: ...

    @abstractmethod
    def _on_error(self, reason: str) -> None: ...

    @abstractmethod
    def _on_recover(self) -> bool: ...

    def _on_shutdown(self) -> None:  # noqa: B027 - optional hook: most backends have nothing to release
        """Release what configure took (ports, threads); optional."""
