"""The simulated MK2: per-link PID on decoupled double integrators, as the paper models the arm.

Each link i is M_i theta_i'' = tau_i (eq. 1) with |tau_i| <= tau_max_i = M_i amax_i (eqs. 3-4, 6)
and |theta_i'| <= vmax_i (eqs. 5, 7: the motor supply voltage). The controller is what an
industrial drive does: a PID position loop per link at a fixed rate (1 kHz by default) on the
encoder reading (quantised to the profile's counts), with velocity feed-forward from the setpoint
stream and acceleration (torque) feed-forward, and a velocity estimate filtered from the encoder
differences. A setpoint may come with look-ahead rows (the setpoints that follow it, one step
apart: a drive's interpolation buffer); between two setpoints the reference runs through them, and
from the last row it has (the setpoint itself without look-ahead) it is extrapolated with that
row's velocity and acceleration for at most `max_extrapolation_s`, then at constant velocity until
the watchdog. So a host that stalls for less than its look-ahead leaves the motion as planned.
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

The controller's own watchdog: when setpoints stop arriving for `watchdog_s` while the arm moves
(counted from the last look-ahead row it was handed, if later: the buffer is what the host
commanded; off the plan, the arm extrapolates no longer than without one), it decelerates the
reference to rest (a protective stop) and reports the fault WATCHDOG until reset. A protective
stop is synchronised: every link decelerates for the same time, the first to reach its
acceleration bound setting it (as eq. 13 sets a segment's time), so the velocity keeps its
direction and an arm moving along a straight line stops on that line, which the planner proved
free. (Each link braking at its own bound would leave the line.)

Time is the model's own: `advance_to(t_s)` steps the physics at the fixed rate up to t, so a test
can run it faster than real time and the daemon can run it against the wall clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mk2spec.gripper import GripperModel
from mk2spec.robot.profile import RobotProfile

FAULT_WATCHDOG = "WATCHDOG"
# Below this the arm is at rest: the encoder quantisation leaves a dither of about one count.
MOVING_RAD_S = 1e-3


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
        self._zero = np.zeros(n)
        self.vref_filt = np.zeros(n)
        self.integral = np.zeros(n)
        self.t = 0.0
        # Setpoint stream: position, velocity feed-forward, arrival time.
        self.sp_pos = self.counts * self.rad_per_count
        self.sp_vel = np.zeros(n)
        self.sp_acc = np.zeros(n)
        self.sp_t = 0.0
        self.sp_ahead: np.ndarray | None = None  # (n, 3 dof) rows after the setpoint, sp_step_s apart
        self.sp_step_s = 0.0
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
        if ahead is not None and len(ahead) and ahead_step_s > 0:
            self.sp_ahead, self.sp_step_s = np.array(ahead, dtype=float), float(ahead_step_s)
        else:
            self.sp_ahead = None
        self.sp_pos = np.array(position_rad, dtype=float)
        zero = np.zeros_like(self.sp_pos)
        self.sp_vel = zero if velocity_rad_s is None else np.array(velocity_rad_s, dtype=float)
        self.sp_acc = zero if acceleration_rad_s2 is None else np.array(acceleration_rad_s2, dtype=float)
        self.sp_t = self.t if stamp_s is None else float(stamp_s)
        self.last_setpoint_t = self.t
        return True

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
        self.sp_ahead = None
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
        ahead = self.t - self.sp_t
        p0, v0, a0 = self.sp_pos, self.sp_vel, self.sp_acc
        rows = self.sp_ahead
        if rows is not None and ahead >= self.sp_step_s:  # the buffer's row j - 1 is at sp_t + j * step
            j = min(int(ahead / self.sp_step_s + 1e-9), len(rows))
            d = p0.shape[0]
            row = rows[j - 1]
            p0, v0, a0 = row[:d], row[d : 2 * d], row[2 * d :]
            ahead -= j * self.sp_step_s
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

    # --- physics -------------------------------------------------------------------------------
    def step(self) -> None:
        dt, p = self.dt, self.params
        # Only a moving reference needs its setpoints: a held one is already safe. The host is
        # silent from the later of its last setpoint and the last row of look-ahead it handed on:
        # while the buffer runs, the arm does what it was told.
        heard = self.last_setpoint_t
        if self.sp_ahead is not None:
            heard = max(heard, self.sp_t + len(self.sp_ahead) * self.sp_step_s)
        if (
            not self.protective_stop
            and self.t - heard > p.watchdog_s
            and (np.any(self.sp_vel != 0) or np.any(self.sp_acc != 0))
        ):
            self.start_protective_stop(FAULT_WATCHDOG)
        if self.reference_source is not None and not self.protective_stop:
            ref = self.reference_source(self.t)
            if ref is not None:
                self.sp_pos, self.sp_vel, self.sp_acc = ref
                self.sp_ahead = None
                self.sp_t = self.last_setpoint_t = self.t
        if self.protective_stop:
            self.stop_ref, self.stop_vel, self.stop_acc = self._stop_profile(self.t + dt - self._stop_t0)
            if not self.faults and not np.any(self.stop_vel):  # an abort, at rest: hold there
                self.protective_stop = False
                self.sp_pos, self.sp_vel, self.sp_acc = self.stop_ref, self._zero, self._zero
                self.sp_ahead = None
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
