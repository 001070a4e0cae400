"""Minimum-time motion along straight lines in joint space: the paper's section 2.

Each link is a double integrator M_i theta_i'' = tau_i (eq. 1) with symmetric torque bounds
(eqs. 3, 6 -> acceleration bounds 4, 8) and symmetric velocity bounds (eqs. 5, 7). For one
segment Theta^k -> Theta^{k+1}, rest to rest:

* each link alone needs t_{i,f}: bang-bang (eqs. 11-12, 17) when (16) holds, else bang-off-bang
  (eqs. 15, 18);
* the segment takes t^k = max_i t_{i,f} (eq. 13); the maximiser is the limiting link j;
* the other links get their bounds scaled by Delta_i / Delta_j (eqs. 14, 21), so every link
  switches at the same instants and the motion stays on the line (10);
* eq. (23) (sufficient: eq. 22) says the scaled bounds respect the real ones. Where they do not,
  the exact optimum on the line is used instead of an ad-hoc slow-down: a trapezoid in the path
  parameter s in [0, 1] with s'max = min_i v_i/|Delta_i| and s''max = min_i a_i/|Delta_i|. It equals
  the paper's result whenever (23) holds and is marked "line-limited" otherwise.

Every profile is written in the path parameter: theta(t) = Theta^k + s(t) (Theta^{k+1} - Theta^k),
with s'' = +A on [0, t_s], 0 on [t_s, t^k - t_s] and -A on [t^k - t_s, t^k].
The arm stops at each via point and the controller settles there (0.2 s on the MK2), so
motion time = sum_k t^k + settle * (number of intermediate stops).

The drive's arrival (not in the paper; docs/motion-core.md, "The final settle"): a motion's last
line may be given per-joint bounds for its braking in its final seconds (the robot profile's
arrival), so that a drive that trails its reference while braking arrives when its setpoints end.
The last line then brakes at A down to s' = A_a z and at A_a = min_i a_arrival_i / |Delta_i| for
the final z seconds (a line so short that all of its braking fits in z brakes at A_a from its
peak); without it (or where A_a >= A) the profile is the paper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mk2spec.motion import MotionKind

BANG_BANG = "bang-bang"
BANG_OFF_BANG = "bang-off-bang"
LINE_LIMITED = "line-limited"

_MOVING_RAD = 1e-12  # joints moving less than this are at rest on the segment
_TOLERANCE = 1e-9  # relative slack when checking eq. (23)


@dataclass(frozen=True)
class JointMinimumTimes:
    """Single-link minimum times (eqs. 12, 16-18), per joint; zero for joints that do not move."""

    switch_s: np.ndarray  # t_{i,s}
    final_s: np.ndarray  # t_{i,f}
    bang_bang: np.ndarray  # True where (16) holds


def joint_minimum_times(
    delta_rad: np.ndarray, velocity_max: np.ndarray, acceleration_max: np.ndarray
) -> JointMinimumTimes:
    """Eqs. (12), (16)-(18) for every joint of one segment (any consistent angle unit)."""
    dist = np.abs(np.asarray(delta_rad, dtype=float))
    v, a = np.asarray(velocity_max, dtype=float), np.asarray(acceleration_max, dtype=float)
    bang_bang = v * v >= a * dist  # eq. (16) squared: v/a >= sqrt(Delta/a)
    ts_bb = np.sqrt(dist / a)  # eq. (12)/(17)
    ts_bob = v / a  # eq. (18)
    switch = np.where(bang_bang, ts_bb, ts_bob)
    final = np.where(bang_bang, 2.0 * ts_bb, dist / v + ts_bob)
    final = np.where(dist > _MOVING_RAD, final, 0.0)
    switch = np.where(dist > _MOVING_RAD, switch, 0.0)
    return JointMinimumTimes(switch, final, bang_bang)


def arrival_profile(dist, velocity_max, acceleration_max, arrival_acceleration, arrival_s):
    """Rest to rest over `dist` at `acceleration_max`, braking at `arrival_acceleration` for the
    last `arrival_s` (module docstring), elementwise: (peak velocity, velocity where the arrival
    phase starts, duration). Distance: v^2 / a - v_a^2 / (2 a) + v_a^2 / (2 b) = dist without a
    coast; with a coast at the speed limit the rest is covered at it; a braking that fits in z
    runs at b from the peak."""
    d, vmax, a, b = (np.asarray(x, dtype=float) for x in (dist, velocity_max, acceleration_max, arrival_acceleration))
    va = b * arrival_s
    v2 = a * d + 0.5 * va * va - 0.5 * a * va * va / b  # < 0: the z seconds alone would overshoot
    v = np.sqrt(np.maximum(v2, 0.0))
    short = v < va
    v = np.where(short, np.sqrt(2.0 * d * a * b / (a + b)), v)
    v = np.minimum(v, vmax)
    va = np.minimum(np.where(short, v, va), v)
    covered = v * v / (2 * a) + (v * v - va * va) / (2 * a) + va * va / (2 * b)
    coast = np.maximum(0.0, d - covered) / np.where(v > 0, v, 1.0)
    return v, va, v / a + coast + (v - va) / a + va / b


def _arrival_profile_1(v_max: float, a: float, b: float, z: float) -> tuple[float, float, float]:
    """`arrival_profile` for one line over s in [0, 1] in plain floats: a line is timed hundreds
    of times per plan, where numpy's per-call cost on scalars is most of the work.
    tests/test_arrival.py checks the two agree."""
    va = b * z
    v2 = a + 0.5 * va * va - 0.5 * a * va * va / b
    v = math.sqrt(v2) if v2 > 0 else 0.0
    if v < va:
        v = va = math.sqrt(2.0 * a * b / (a + b))
    v = min(v, v_max)
    va = min(va, v)
    covered = v * v / (2 * a) + (v * v - va * va) / (2 * a) + va * va / (2 * b)
    coast = max(0.0, 1.0 - covered) / v if v > 0 else 0.0
    return v, va, v / a + coast + (v - va) / a + va / b


def direct_lower_bound_s(delta_rad: np.ndarray, velocity_max, acceleration_max, arrival=None) -> np.ndarray:
    """No motion from a to a + delta is faster: max_i t_{i,f} (eq. 13), each joint alone; with
    the drive's `arrival` each joint alone ends in its arrival phase as a last line does.
    Vectorised over the leading axes of delta (..., dof)."""
    delta = np.asarray(delta_rad, dtype=float)
    final = joint_minimum_times(delta, velocity_max, acceleration_max).final_s
    if arrival is not None and arrival[1] > 0:
        b = np.minimum(np.asarray(arrival[0], dtype=float), acceleration_max)
        dist = np.abs(delta)
        _, _, t = arrival_profile(dist, velocity_max, acceleration_max, b, arrival[1])
        final = np.where((dist > _MOVING_RAD) & (b < np.asarray(acceleration_max) * (1 - _TOLERANCE)), t, final)
    return final.max(axis=-1)


@dataclass(frozen=True)
class SegmentTiming:
    """The timed straight line Theta^k -> Theta^{k+1} (eq. 10), as a profile of s in [0, 1]."""

    start_rad: np.ndarray
    delta_rad: np.ndarray
    duration_s: float  # t^k
    switch_s: float  # t_s, end of the acceleration phase
    path_acceleration_1_s2: float  # A = s''max
    path_velocity_peak_1_s: float  # s' reached at t_s
    profile: str  # BANG_BANG, BANG_OFF_BANG or LINE_LIMITED
    limiting_joint: int  # j of eq. (13), 0-based
    lower_bound_s: float  # max_i t_{i,f}: what the segment would take with no line to follow
    arrival_s: float = 0.0  # the final phase at the drive's arrival bound (0: the paper's profile)
    arrival_acceleration_1_s2: float = 0.0  # A_a, its s''
    arrival_cost_s: float = 0.0  # what the arrival phase added to the paper's t^k

    @property
    def end_rad(self) -> np.ndarray:
        return self.start_rad + self.delta_rad

    @property
    def peak_velocity_rad_s(self) -> np.ndarray:
        """Per joint: |delta| s'max (eq. 10: every joint moves in proportion along the line)."""
        return np.abs(self.delta_rad) * self.path_velocity_peak_1_s

    @property
    def peak_acceleration_rad_s2(self) -> np.ndarray:
        return np.abs(self.delta_rad) * self.path_acceleration_1_s2

    def sample_q(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q, q', q'' (k, dof) at times t (eq. 10: Theta^k + s(t) delta), and s, s' there."""
        s, sd, sdd = self.sample_s(np.atleast_1d(np.asarray(t_s, dtype=float)))
        d = self.delta_rad
        return self.start_rad + s[:, None] * d, sd[:, None] * d, sdd[:, None] * d, s, sd

    @property
    def line_cost_s(self) -> float:
        """Time lost to keeping the motion on the line (zero unless LINE_LIMITED)."""
        return self.duration_s - self.arrival_cost_s - self.lower_bound_s

    def sample_s(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path parameter s, s', s'' at times t; at rest (s' = s'' = 0) before 0 and from the end on."""
        raw = np.asarray(t_s, dtype=float)
        if self.arrival_s > 0:
            return self._sample_with_arrival(raw)
        t = np.clip(raw, 0.0, self.duration_s)
        a, ts, T, v = self.path_acceleration_1_s2, self.switch_s, self.duration_s, self.path_velocity_peak_1_s
        accel = t < ts
        decel = t > T - ts
        s = np.where(
            accel, 0.5 * a * t * t, np.where(decel, 1.0 - 0.5 * a * (T - t) ** 2, 0.5 * a * ts * ts + v * (t - ts))
        )
        sd = np.where(accel, a * t, np.where(decel, a * (T - t), v))
        sdd = np.where(accel, a, np.where(decel, -a, 0.0))
        rest = (raw < 0.0) | (raw >= T)
        return s, np.where(rest, 0.0, sd), np.where(rest, 0.0, sdd)

    def _sample_with_arrival(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s'' = A to s' = v, coast, -A down to v_a = A_a z, then -A_a for the last z seconds."""
        a, ts, T, v = self.path_acceleration_1_s2, self.switch_s, self.duration_s, self.path_velocity_peak_1_s
        aa, z = self.arrival_acceleration_1_s2, self.arrival_s
        va = aa * z
        t3 = T - z  # start of the arrival phase
        t2 = t3 - (v - va) / a  # start of the braking at A
        s1 = 0.5 * a * ts * ts
        s2 = s1 + v * (t2 - ts)
        t = np.clip(raw, 0.0, T)
        tb = t - t2
        sigma = T - t
        s = np.select(
            [t < ts, t < t2, t < t3],
            [0.5 * a * t * t, s1 + v * (t - ts), s2 + v * tb - 0.5 * a * tb * tb],
            1.0 - 0.5 * aa * sigma * sigma,
        )
        sd = np.select([t < ts, t < t2, t < t3], [a * t, np.full_like(t, v), v - a * tb], aa * sigma)
        sdd = np.select([t < ts, t < t2, t < t3], [np.full_like(t, a), np.zeros_like(t), np.full_like(t, -a)], -aa)
        rest = (raw < 0.0) | (raw >= T)
        return s, np.where(rest, 0.0, sd), np.where(rest, 0.0, sdd)


def _trapezoid(path_acceleration: float, path_velocity_max: float) -> tuple[float, float, float]:
    """Rest-to-rest minimum time over s in [0, 1]: (switch time, duration, peak s')."""
    if path_velocity_max * path_velocity_max >= path_acceleration:  # eq. (16) for distance 1
        ts = math.sqrt(1.0 / path_acceleration)
        return ts, 2.0 * ts, path_acceleration * ts
    ts = path_velocity_max / path_acceleration
    return ts, 1.0 / path_velocity_max + ts, path_velocity_max


def _with_arrival(seg: SegmentTiming, velocity_max, arrival: tuple[np.ndarray, float]) -> SegmentTiming:
    """The line's profile with its last z seconds at the drive's arrival bound A_a (module
    docstring; `arrival_profile` over s in [0, 1]), or the paper's where that bound does not bind."""
    acc, z = arrival
    inv = 1.0 / np.maximum(np.abs(seg.delta_rad), _MOVING_RAD)  # a joint at rest bounds nothing
    aa = float((acc * inv).min())
    a = seg.path_acceleration_1_s2
    if aa >= a * (1 - _TOLERANCE) or z <= 0:
        return seg
    v, va, duration = _arrival_profile_1(float((velocity_max * inv).min()), a, aa, z)
    return SegmentTiming(
        seg.start_rad,
        seg.delta_rad,
        duration,
        v / a,
        a,
        v,
        seg.profile,
        seg.limiting_joint,
        seg.lower_bound_s,
        va / aa,
        aa,
        duration - seg.duration_s,
    )


def time_segment(start_rad, end_rad, velocity_max, acceleration_max, arrival=None) -> SegmentTiming:
    """The minimum-time rest-to-rest motion along one straight line (eqs. 11-23); with
    `arrival` (per-joint bounds, seconds: the robot profile's) its end at the drive's arrival."""
    start = np.asarray(start_rad, dtype=float)
    delta = np.asarray(end_rad, dtype=float) - start
    v, a = np.asarray(velocity_max, dtype=float), np.asarray(acceleration_max, dtype=float)
    dist = np.abs(delta)
    if not np.any(dist > _MOVING_RAD):
        raise ValueError("time_segment: start and end coincide; a segment must move at least one joint")
    jt = joint_minimum_times(delta, v, a)
    j = int(np.argmax(jt.final_s))  # eq. (13): the limiting link
    duration = float(jt.final_s[j])
    # Scaling (14)/(21) expressed on the path parameter: all links share A and the peak s'.
    path_acc = a[j] / dist[j]
    switch = float(jt.switch_s[j])
    peak = path_acc * switch
    profile = BANG_BANG if jt.bang_bang[j] else BANG_OFF_BANG
    # Eq. (23): the scaled acceleration and velocity of every link within its own bounds.
    fits = np.all(dist * path_acc <= a * (1 + _TOLERANCE)) and np.all(dist * peak <= v * (1 + _TOLERANCE))
    if not fits:
        moving = dist > _MOVING_RAD
        path_acc = float(np.min(a[moving] / dist[moving]))
        path_vel = float(np.min(v[moving] / dist[moving]))
        switch, line_duration, peak = _trapezoid(path_acc, path_vel)
        duration, profile = max(line_duration, duration), LINE_LIMITED
    seg = SegmentTiming(start, delta, duration, switch, float(path_acc), float(peak), profile, j, float(jt.final_s[j]))
    return seg if arrival is None else _with_arrival(seg, v, arrival)


@dataclass(frozen=True)
class Trajectory:
    """Timed path: segments run one after another with a settle dwell at each via point."""

    waypoints_rad: np.ndarray  # (n, dof)
    segments: tuple[SegmentTiming, ...]
    settle_s: float
    start_times_s: np.ndarray  # start of each segment
    kind = MotionKind.STOPS  # mk2spec.motion.Motion

    @property
    def stops(self) -> tuple[int, ...]:
        """Every via point: the paper's arm comes to rest at each."""
        return tuple(range(1, len(self.waypoints_rad) - 1))

    @property
    def motion_time_s(self) -> float:
        """Sum of t^k plus the settle time at every intermediate stop (the paper's section 3)."""
        return float(sum(s.duration_s for s in self.segments) + self.settle_s * max(0, len(self.segments) - 1))

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions, velocities and accelerations (len(t), dof) at times t (vectorised).

        Before 0 the arm is at the first waypoint, during a settle dwell and after the end at rest
        on the reached waypoint.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        dof = self.waypoints_rad.shape[1]
        q = np.repeat(self.waypoints_rad[:1], t.size, axis=0)
        qd = np.zeros((t.size, dof))
        qdd = np.zeros((t.size, dof))
        if not self.segments:
            return q, qd, qdd
        k = np.clip(np.searchsorted(self.start_times_s, t, side="right") - 1, 0, len(self.segments) - 1)
        for idx, seg in enumerate(self.segments):
            mask = k == idx
            if not mask.any():
                continue
            local = t[mask] - self.start_times_s[idx]
            s, sd, sdd = seg.sample_s(local)
            q[mask] = seg.start_rad + s[:, None] * seg.delta_rad
            qd[mask] = sd[:, None] * seg.delta_rad
            qdd[mask] = sdd[:, None] * seg.delta_rad
        before = t < 0
        q[before] = self.waypoints_rad[0]
        qd[before] = 0.0
        qdd[before] = 0.0
        return q, qd, qdd


def time_path(waypoints_rad, velocity_max, acceleration_max, settle_s: float, arrival=None) -> Trajectory:
    """Time every line of a path Theta^1..Theta^n (eq. 9); the arm stops at each via point. The
    drive's `arrival` applies to the last line only: at a via point the settle dwell waits for it."""
    wp = np.atleast_2d(np.asarray(waypoints_rad, dtype=float))
    last = len(wp) - 2
    segments = tuple(
        time_segment(wp[k], wp[k + 1], velocity_max, acceleration_max, arrival if k == last else None)
        for k in range(len(wp) - 1)
    )
    starts = np.zeros(len(segments))
    for k in range(1, len(segments)):
        starts[k] = starts[k - 1] + segments[k - 1].duration_s + settle_s
    return Trajectory(wp, segments, float(settle_s), starts)
