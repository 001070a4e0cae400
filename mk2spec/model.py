"""The simulated MK2: per-link PID on decoupled double integrators, as the paper models the arm.

Each link i is M_i theta_i'' = tau_i (eq. 1) with |tau_i| <= tau_max_i = M_i amax_i (eqs. 3-4, 6)
and |theta_i'| <= vmax_i (eqs. 5, 7: the motor supply voltage). The controller is what an
industrial drive does: a PID position loop per link at a fixed rate (1 kHz by default) on the
encoder reading (quantised to the profile's counts), with velocity feed-forward from the setpoint
stream and acceleration (torque) feed-forward, and a velocity estimate filtered from the encoder
differences. A setpoint may come with look-ahead rows (the setpoints that follow it, one step
apart), or rows alone (`write_rows`): they go into the drive's interpolation buffer
(mk2spec.row_buffer), which the reference runs through on the drive's own clock. A host that
stalls for less than the future it handed on leaves the motion as planned; a buffer that runs dry
while the arm moves is a stop along its rows' path, the fault UNDERRUN. A setpoint without
look-ahead (a stream without a buffer) is extrapolated with its velocity and acceleration for at
most `max_extrapolation_s`, then at constant velocity until the watchdog.
Without the acceleration feed-forward a feedback loop cannot follow a profile that already uses
the whole torque (eq. 13 makes the limiting link do exactly that): it would lag by about 2 / wn,
50 ms.

Feed-forward: the acceleration feed-forward uses the drive's estimate of the link inertia, 90% of
the true one by default (an estimate is never exact, and a fruit in the gripper changes it); the
velocity reference goes through the same delay and filter as the velocity measurement. The small
tracking error this leaves at the end of a line is what the controller settles out at each stop.

Gains: a critically damped PD with natural frequency wn, Kp = wn^2, Kd = 2 wn (per unit inertia),
and an optional integral (Ki = Kp / integral_time_s, off by default: a double integrator without
load needs none) with anti-windup. wn = 29 rad/s is calibrated on what the MK2 does in the paper
(section 3: about 0.2 s at every stop): on the default greenhouse's picks the stop at a via point
plus the final approach into the 0.05 deg arrival band take what the computed 0.2 s per stop says,
within 2.5% of the motion time. On random lines from home a line's end settles to one encoder
count and zero velocity in 0.16 s median (0.11-0.20 s for 80% of them); with 26 rad/s it was
0.18 s median, but the picks' via points took up to 0.29 s (+5.5% on a motion).

Torque: the drive saturates at torque_headroom x M amax. The planner uses M amax (eq. 3: the
continuous current that does not overheat the motor) and the limiting link of every segment uses
all of it (eq. 13), so a drive saturating exactly there could never correct a tracking error in
the direction of the motion: every small bias (the integration, the encoder, the velocity
estimate's lag) would accumulate into ~50 ms of lag. Servo amplifiers have a peak current above
the continuous one; the default 1.2 models that. With 1.0 the arm lags, as the tests show.

The controller's own watchdog (setpoints without look-ahead): when they stop arriving for
`watchdog_s` while the arm moves, it decelerates the reference to rest (a protective stop) and
reports the fault WATCHDOG until reset. With a buffer, its rows are what the host commanded: the
watchdog counts from the last of them, and running out of them while moving is the UNDERRUN stop,
which brakes along the rows' own path (a smooth motion's curve too) within the joint bounds; the
host's halt (`halt_on_path`: an operator's stop) is that brake asked for, with no fault. A protective
stop is synchronised: every link decelerates for the same time, the first to reach its
acceleration bound setting it (as eq. 13 sets a segment's time), so the velocity keeps its
direction and an arm moving along a straight line stops on that line, which the planner proved
free. (Each link braking at its own bound would leave the line.)

Time is the model's own: `advance_to(t_s)` steps the physics at the fixed rate up to t, so a test
can run it faster than real time and the daemon can run it against the wall clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mk2spec.gripper import GripperModel
from mk2spec.robot.profile import RobotProfile
from mk2spec.row_buffer import RowBuffer

FAULT_WATCHDOG = "WATCHDOG"
FAULT_UNDERRUN = "UNDERRUN"
# Below this the arm is at rest: the encoder quantisation leaves a dither of about one count.
MOVING_RAD_S = 1e-3
# The encoder readings kept: a drive that reads a SYNC or tick frame late still samples the position
# its slot saw (`counts_at`). A host that stalled sends its late tick when it wakes, naming a slot
# up to the stall ago (the tick clock names a counter within half its modulus: 0.64 s at 200 Hz on
# the MK2 stream, 0.48 s at 250 Hz on CAN; beyond 0.5 s pickd's own dead-loop FAULT acts). With
# 256 ms kept, a 400 ms stall's late tick read the oldest kept, a position from mid-stall, which
# the host set against its slot's row: a false following error of ~10 deg (docs/benchmarks.md).
HISTORY_S = 1.0


@dataclass(frozen=True)
class SimParams:
    rate_hz: float = 1000.0
    torque_headroom: float = 1.2  # drive peak current / the planning bound M amax (eq. 3)
    velocity_headroom: float = 1.0  # motor speed limit / the planning bound vmax (eq. 5)
    feedforward_inertia_ratio: float = 0.9  # the drive's estimate of M_i / the true M_i
    natural_frequency_rad_s: float = 29.0
    damping_ratio: float = 1.0
    integral_time_s: float = 0.0  # 0: no integral action (a double integrator needs none)
    velocity_filter_s: float = 0.002  # < 0: feed back the true velocity (an ideal observer)
    max_extrapolation_s: float = 0.010  # then constant velocity until the watchdog
    watchdog_s: float = 0.050
    in_position_counts: int = 1
    in_position_velocity_counts_s: float = 200.0
    coulomb_friction_rad_s2: tuple[float, ...] = ()  # per link, as an acceleration; () = none
    encoder_noise_counts: float = 0.0
    seed: int = 0
    gripper_close_s: float = 0.25  # the gripper (mk2spec.gripper): closing and opening times
    gripper_open_s: float = 0.15
    gripper_miss_rate: float = 0.0  # fault injection: this fraction of grasps closes on nothing


@dataclass
class Injection:
    """Faults a test can inject into the simulated arm."""

    blocked: set[int] = field(default_factory=set)  # links that cannot move (a collision, a brake)
    load_rad_s2: dict[int, float] = field(default_factory=dict)  # extra constant load, as an acceleration
    dead_encoder: set[int] = field(default_factory=set)  # encoders that stop counting


@dataclass(frozen=True)
class SimState:
    t_s: float
    position_rad: np.ndarray  # from the encoder (quantised)
    velocity_rad_s: np.ndarray  # filtered estimate
    counts: np.ndarray  # encoder counts, link side
    true_position_rad: np.ndarray
    true_velocity_rad_s: np.ndarray
    in_position: bool
    moving: bool
    protective_stop: bool
    faults: tuple[str, ...]
    reference_rad: np.ndarray | None = None  # what the controller followed at this instant
    gripper: str = "open"  # mk2spec.gripper.GRIPPER_STATES


def synchronised_stop(p0: np.ndarray, v0: np.ndarray, amax: np.ndarray):
    """A stop from (p0, v0) in which every axis decelerates for the same time t_stop =
    max_i |v0_i| / amax_i: constant deceleration -v0 / t_stop, the velocity keeps its direction.
    Returns tau -> (position, velocity, acceleration)."""
    t_stop = float(np.max(np.abs(v0) / amax))
    zero = np.zeros_like(v0)
    if t_stop <= 0:
        return lambda tau: (p0, zero, zero)
    acc = -v0 / t_stop
    rest = p0 + 0.5 * v0 * t_stop

    def at(tau: float):
        if tau >= t_stop:
            return rest, zero, zero
        tau = max(tau, 0.0)
        return p0 + v0 * tau + 0.5 * acc * tau * tau, v0 + acc * tau, acc

    return at


class Mk2Model:
    def __init__(self, profile: RobotProfile, params: SimParams = SimParams(), initial_rad: np.ndarray | None = None):
        self.profile = profile
        self.params = params
        n = profile.dof
        self.dt = 1.0 / params.rate_hz
        self.rad_per_count = profile.rad_per_count.astype(float)
        self.amax = profile.acceleration_max_rad_s2.astype(float)
        self.vmax = profile.velocity_max_rad_s.astype(float)
        wn, zeta = params.natural_frequency_rad_s, params.damping_ratio
        self.kp = wn * wn
        self.kd = 2.0 * zeta * wn
        self.ki = self.kp / params.integral_time_s if params.integral_time_s > 0 else 0.0
        self.friction = np.zeros(n) if not params.coulomb_friction_rad_s2 else np.array(params.coulomb_friction_rad_s2)
        # Constants of the hot step, computed once.
        self._has_friction = bool(np.any(self.friction > 0))
        self._acc_max = params.torque_headroom * self.amax  # tau_max / M
        self._w_max = params.velocity_headroom * self.vmax
        self._ideal_velocity = params.velocity_filter_s < 0
        self._alpha = self.dt / (max(params.velocity_filter_s, 0.0) + self.dt)
        self._count_rate = self.rad_per_count / self.dt
        self.rng = np.random.default_rng(params.seed)
        q0 = profile.home_rad.copy() if initial_rad is None else np.array(initial_rad, dtype=float)
        self.theta = q0.copy()
        self.omega = np.zeros(n)
        self.counts = np.round(self.theta / self.rad_per_count).astype(np.int64)
        self.vel_est = np.zeros(n)
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=math.ceil(HISTORY_S / self.dt) + 1)
        self._zero = np.zeros(n)
        self.vref_filt = np.zeros(n)
        self.integral = np.zeros(n)
        self.t = 0.0
        # Setpoint stream: position, velocity feed-forward, arrival time.
        self.sp_pos = self.counts * self.rad_per_count
        self.sp_vel = np.zeros(n)
        self.sp_acc = np.zeros(n)
        self.sp_t = 0.0
        # The interpolation buffer (rows with look-ahead); `buffered` while the host uses it.
        self.buffer = RowBuffer(self.amax)
        self.buffered = False
        self._buffer_ref: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_setpoint_t = -math.inf
        self.protective_stop = False
        self.stop_ref = self.sp_pos.copy()
        self.stop_vel = np.zeros(n)
        self.stop_acc = np.zeros(n)
        self._stop_profile = None  # tau -> (p, v, a) of the protective stop
        self._stop_t0 = 0.0
        self.faults: list[str] = []
        self.servo_on = True
        self.inject = Injection()
        self.gripper = GripperModel(
            params.gripper_close_s, params.gripper_open_s, params.gripper_miss_rate, seed=params.seed
        )
        # The controller's own interpolator (program mode): t -> (p, v, a) or None, asked at every
        # physics step, so the reference does not depend on how often the I/O side gets to run.
        self.reference_source = None
        # A benchmark's record of the links' own angles: .add(t_s, theta_rad) every step
        # (firmware_sim.trace.ArmTrace), None for none.
        self.trace = None

    # --- the setpoint side --------------------------------------------------------------------
    def set_setpoint(
        self,
        position_rad: np.ndarray,
        velocity_rad_s: np.ndarray | None = None,
        acceleration_rad_s2: np.ndarray | None = None,
        stamp_s: float | None = None,
        ahead: np.ndarray | None = None,
        ahead_step_s: float = 0.0,
    ) -> bool:
        """Accept a setpoint valid at `stamp_s` (default: the model's current time, which lags the
        caller's clock by up to one physics step), with the look-ahead rows [q, q', q''] that
        follow it `ahead_step_s` apart; refused (False) during a protective stop."""
        if self.protective_stop:
            return False
        self.sp_pos = np.array(position_rad, dtype=float)
        zero = np.zeros_like(self.sp_pos)
        self.sp_vel = zero if velocity_rad_s is None else np.array(velocity_rad_s, dtype=float)
        self.sp_acc = zero if acceleration_rad_s2 is None else np.array(acceleration_rad_s2, dtype=float)
        self.sp_t = self.t if stamp_s is None else float(stamp_s)
        self.last_setpoint_t = self.t
        if ahead is not None and len(ahead) and ahead_step_s > 0:
            rows = np.vstack((np.concatenate((self.sp_pos, self.sp_vel, self.sp_acc)), ahead))
            return self.write_rows(self.sp_t, float(ahead_step_s), rows)
        self.buffered, self._buffer_ref = False, None
        self.buffer.clear()
        return True

    def write_rows(self, first_stamp_s: float, step_s: float, rows: np.ndarray) -> bool:
        """Rows [q, q', q''] `step_s` apart from `first_stamp_s` into the buffer, replacing what it
        held from that stamp on; refused (False) during a protective stop. No rows: the host is
        alive and has nothing new."""
        if self.protective_stop:
            return False
        self.last_setpoint_t = self.t
        if len(rows):
            if not self.buffered:  # from a held setpoint: the buffer starts where the stream stands
                self.buffer.clear()
            self.buffer.write(first_stamp_s, step_s, rows, self.t)
            self.buffered = True
            self._buffer_ref = None
        return True

    def halt_on_path(self, at_s: float) -> bool:
        """The host's halt (mk2spec.row_buffer, `RowBuffer.halt`): brake along the buffer's rows
        from buffer time `at_s` to rest, and hold there, with no fault. False where the drive is
        not following a buffer, or is already stopping."""
        if not self.buffered or self.protective_stop:
            return False
        self._buffer_ref = None
        return self.buffer.halt(at_s)

    @property
    def halting(self) -> bool:
        """A host's halt not yet at rest."""
        return self.buffered and self.buffer.halting

    @property
    def buffer_fill_s(self) -> float:
        """The future the drive holds (s), 0 without a buffer."""
        return self.buffer.fill_s(self.t) if self.buffered else 0.0

    def reset(self) -> bool:
        """Clear faults and the protective stop once the arm is at rest; hold where it is."""
        if np.any(np.abs(self.omega) > MOVING_RAD_S):
            return False
        self.faults.clear()
        self.protective_stop = False
        self.gripper.reset()
        self.sp_pos = self.counts * self.rad_per_count
        self.sp_vel[:] = 0.0
        self.sp_acc[:] = 0.0
        self.buffered, self._buffer_ref = False, None
        self.buffer.clear()
        self.integral[:] = 0.0
        self.last_setpoint_t = self.t
        return True

    def _reference(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity and acceleration feed-forward at the model's time.

        The last setpoint is extrapolated with its velocity and acceleration for up to
        max_extrapolation_s; past that (setpoints late) with the velocity it had reached and no
        acceleration, until the watchdog starts the protective stop from there."""
        if self.protective_stop:
            return self.stop_ref, self.stop_vel, self.stop_acc
        if self.buffered:
            if self._buffer_ref is None:
                self._buffer_ref = self.buffer.reference(self.t, 0.0)
            return self._buffer_ref
        ahead = self.t - self.sp_t
        p0, v0, a0 = self.sp_pos, self.sp_vel, self.sp_acc
        limit = self.params.max_extrapolation_s
        if ahead <= limit:
            return p0 + v0 * ahead + 0.5 * a0 * ahead * ahead, v0 + a0 * ahead, a0
        v_end = v0 + a0 * limit
        p_end = p0 + v0 * limit + 0.5 * a0 * limit * limit
        return p_end + v_end * (ahead - limit), v_end, self._zero

    def start_protective_stop(self, reason: str | None) -> None:
        """Decelerate the reference to rest along its direction (synchronised_stop) and hold.

        With a reason the fault latches and setpoints are refused until reset; without one (the
        host's abort) setpoints are accepted again once the reference is at rest."""
        if self.protective_stop:
            if reason is not None and reason not in self.faults:
                self.faults.append(reason)
            return
        ref, vel, _ = self._reference()
        self.stop_ref, self.stop_vel = ref.copy(), vel.copy()
        self._stop_profile, self._stop_t0 = synchronised_stop(ref, vel, self.amax), self.t
        self.protective_stop = True
        if reason is not None and reason not in self.faults:
            self.faults.append(reason)

    def _start_underrun(self) -> None:
        """The buffer ran dry while moving: brake along its rows (RowBuffer.reference does), latch
        UNDERRUN, refuse setpoints until reset."""
        self.stop_ref, self.stop_vel, self.stop_acc = self._buffer_ref
        self.protective_stop = True
        self._stop_t0 = self.t
        self._stop_profile = self._underrun_brake
        if FAULT_UNDERRUN not in self.faults:
            self.faults.append(FAULT_UNDERRUN)

    def _underrun_brake(self, tau_s: float):
        return self.buffer.reference(self._stop_t0 + tau_s, self.dt)

    # --- physics -------------------------------------------------------------------------------
    def step(self) -> None:
        dt, p = self.dt, self.params
        # Only a moving reference needs its setpoints: a held one is already safe. A buffer's rows
        # are what the host commanded: while they run the arm does what it was told, and running
        # out of them while moving is the UNDERRUN stop on their path.
        if self.buffered and not self.protective_stop:
            self._buffer_ref = self.buffer.reference(self.t + dt, dt)
            if self.buffer.braking and not self.buffer.halting:
                self._start_underrun()
        elif (
            not self.protective_stop
            and self.t - self.last_setpoint_t > p.watchdog_s
            and (np.any(self.sp_vel != 0) or np.any(self.sp_acc != 0))
        ):
            self.start_protective_stop(FAULT_WATCHDOG)
        if self.reference_source is not None and not self.protective_stop:
            ref = self.reference_source(self.t)
            if ref is not None:
                self.sp_pos, self.sp_vel, self.sp_acc = ref
                self.buffered = False
                self.sp_t = self.last_setpoint_t = self.t
        if self.protective_stop:
            self.stop_ref, self.stop_vel, self.stop_acc = self._stop_profile(self.t + dt - self._stop_t0)
            if not self.faults and not np.any(self.stop_vel):  # an abort, at rest: hold there
                self.protective_stop = False
                self.sp_pos, self.sp_vel, self.sp_acc = self.stop_ref, self._zero, self._zero
                self.buffered = False
                self.sp_t = self.last_setpoint_t = self.t
        ref, vff, aff = self._reference()
        err = ref - self.counts * self.rad_per_count
        if self._ideal_velocity:
            vel_fb, vel_ref = self.omega, vff
        else:
            # The measured velocity is a backward difference (dt/2 old) through a low-pass; the
            # reference velocity goes through the same delay and filter, so that the damping term
            # compares like with like instead of braking every acceleration by Kd * a * lag.
            self.vref_filt += self._alpha * ((vff - 0.5 * dt * aff) - self.vref_filt)
            vel_fb, vel_ref = self.vel_est, self.vref_filt
        # Per unit inertia: acc = tau / M, saturated at the drive's limit (eqs. 3-4, 6).
        acc = p.feedforward_inertia_ratio * aff + self.kp * err + self.kd * (vel_ref - vel_fb)
        if self.ki:
            acc += self.ki * self.integral
            self.integral += np.where(np.abs(acc) >= self._acc_max, 0.0, err * dt)  # anti-windup
        acc = np.minimum(np.maximum(acc, -self._acc_max), self._acc_max)
        if self.inject.load_rad_s2:
            for i, a in self.inject.load_rad_s2.items():
                acc[i] -= a
        if self._has_friction:  # Coulomb friction opposes motion, or holds a link the drive cannot move
            moving = np.abs(self.omega) > 1e-9
            acc -= np.where(
                moving, np.sign(self.omega) * self.friction, np.sign(acc) * np.minimum(np.abs(acc), self.friction)
            )
        omega = self.omega + acc * dt
        self.omega = np.minimum(np.maximum(omega, -self._w_max), self._w_max)  # eq. (5): velocity bound
        for i in self.inject.blocked:
            self.omega[i] = 0.0
        self.theta = self.theta + self.omega * dt
        old = self.counts
        fresh = np.rint(self.theta / self.rad_per_count).astype(np.int64)
        if p.encoder_noise_counts > 0:
            fresh += np.rint(self.rng.normal(0, p.encoder_noise_counts, fresh.shape)).astype(np.int64)
        for i in self.inject.dead_encoder:
            fresh[i] = old[i]
        self.counts = fresh
        self.vel_est += self._alpha * ((fresh - old) * self._count_rate - self.vel_est)
        self.t += dt
        self._history.append((self.t, fresh))
        if self.trace is not None:
            self.trace.add(self.t, self.theta)

    def counts_at(self, t_s: float) -> np.ndarray:
        """The encoder as it read at model time t_s (the step at or before it), within the last
        HISTORY_S; the oldest kept before that, the newest after now."""
        h = self._history
        if not h or t_s >= self.t:
            return self.counts
        back = min(int((self.t - t_s) / self.dt + 1e-9), len(h) - 1)
        return h[-1 - back][1]

    def advance_to(self, t_s: float) -> None:
        """Step the physics at its fixed rate up to time t_s (model seconds)."""
        while self.t + self.dt <= t_s + 1e-12:
            self.step()
        self.gripper.advance_to(self.t)

    def in_position_at(self, target_rad: np.ndarray) -> bool:
        """Every encoder within in_position_counts of the target, every velocity estimate low."""
        err_counts = np.abs(np.round(target_rad / self.rad_per_count) - self.counts)
        vel_counts = np.abs(self.vel_est / self.rad_per_count)
        return bool(
            np.all(err_counts <= self.params.in_position_counts)
            and np.all(vel_counts <= self.params.in_position_velocity_counts_s)
        )

    def state(self) -> SimState:
        ref, _, _ = self._reference()
        in_pos = self.in_position_at(ref)
        return SimState(
            self.t,
            self.counts * self.rad_per_count,
            self.vel_est.copy(),
            self.counts.copy(),
            self.theta.copy(),
            self.omega.copy(),
            in_pos,
            bool(np.any(np.abs(self.omega) > MOVING_RAD_S)),
            self.protective_stop,
            tuple(self.faults),
            np.array(ref, dtype=float),
            self.gripper.state,
        )
