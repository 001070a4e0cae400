"""Motions that do not stop: the paper's future work (section 5). The planner proves its lines
free with the enlarged margin; each via point's corner is then replaced by a parabolic blend
that is proved free itself, and the whole path is timed in minimum time along it
(daemon.core.topp) instead of stopping at every via point.

The path is parameterised by joint-space arc length s (rad). Line k runs from waypoint w_k to
w_{k+1} with unit direction d_k. At an interior via point w_k a blend of half-length r_k
replaces the corner:

    q(t) = w_k - d_{k-1} r_k + d_{k-1} t + (d_k - d_{k-1}) t^2 / (4 r_k),    t in [0, 2 r_k]

It leaves the incoming line and joins the outgoing one tangentially (q' continuous, q'' constant
on the blend), so the path length is unchanged and r_k <= half of each neighbouring line keeps
blends apart. A blend is certified like a line (daemon.core.line_validator): along it every joint
moves at most 2 r_k max(|d_{k-1,j}|, |d_{k,j}|) per unit of its parameter, the displacement bound
that certifies straight lines holds for any path with bounded joint speed. A blend that does not
certify is halved (r_k / 2, ...); one that never does leaves the corner, where the arm stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.core.topp import PathGrid, PathTiming
from mk2spec.motion import MotionKind

_MIN_RADIUS = 1e-3  # rad of arc length: below this a blend buys nothing; the arm stops at the corner
_HALVINGS = 6


@dataclass(frozen=True)
class Piece:
    """q(s) = q0 + dq0 (s - s0) + 0.5 ddq (s - s0)^2 on [s0, s1]."""

    s0: float
    s1: float
    q0: np.ndarray
    dq0: np.ndarray
    ddq: np.ndarray
    blend: bool

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = (np.asarray(s, dtype=float) - self.s0)[:, None]
        return self.q0 + self.dq0 * t + 0.5 * self.ddq * t * t, self.dq0 + self.ddq * t


@dataclass(frozen=True)
class BlendedPath:
    waypoints_rad: np.ndarray  # (n, dof): the planner's polygon
    radii: np.ndarray  # (n,): blend half-length at each waypoint (0 at the ends and at stops)
    pieces: tuple[Piece, ...]

    @property
    def length(self) -> float:
        return self.pieces[-1].s1 if self.pieces else 0.0

    @property
    def stops(self) -> tuple[int, ...]:
        """Interior waypoints where the arm still stops (no blend)."""
        return tuple(k for k in range(1, len(self.waypoints_rad) - 1) if self.radii[k] <= 0)

    def _index(self, s) -> tuple[np.ndarray, np.ndarray]:
        """s clipped to the path, and the piece each value falls on."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        starts = np.array([p.s0 for p in self.pieces])
        return s, np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(self.pieces) - 1)

    def evaluate(self, s) -> tuple[np.ndarray, np.ndarray]:
        """q(s) and q'(s) (vectorised)."""
        s, idx = self._index(s)
        dof = self.waypoints_rad.shape[1]
        q, dq = np.empty((s.size, dof)), np.empty((s.size, dof))
        for k in np.unique(idx):
            m = idx == k
            q[m], dq[m] = self.pieces[k].at(s[m])
        return q, dq

    def from_point(self, q_rad: np.ndarray) -> BlendedPath:
        """The path with a straight run from `q_rad` to its start put first (the arm a few counts
        off the path where a controller's own stop left it); the junction is a corner, at rest."""
        q = np.asarray(q_rad, dtype=float)
        length = float(np.linalg.norm(self.pieces[0].q0 - q))
        if length <= 1e-12:
            return self
        run = Piece(0.0, length, q, (self.pieces[0].q0 - q) / length, np.zeros_like(q), False)
        moved = tuple(Piece(p.s0 + length, p.s1 + length, p.q0, p.dq0, p.ddq, p.blend) for p in self.pieces)
        return BlendedPath(np.vstack([q, self.waypoints_rad]), np.concatenate(([0.0], self.radii)), (run, *moved))

    def tail(self, s: float) -> BlendedPath:
        """The path from parameter s on, re-based to start at 0 (what is left of a motion that
        stopped or is re-timed there): the piece under s cut there, the corners whose blends have
        not begun kept as its via points (a blend already entered is a piece, not a corner)."""
        s = float(np.clip(s, 0.0, self.length))
        wp, r = self.waypoints_rad, self.radii
        at = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))))
        pieces = []
        for p in self.pieces:
            if p.s1 <= s + 1e-12:
                continue
            if p.s0 < s:
                q, dq = p.at(np.array([s]))
                pieces.append(Piece(0.0, p.s1 - s, q[0], dq[0], p.ddq, p.blend))
            else:
                pieces.append(Piece(p.s0 - s, p.s1 - s, p.q0, p.dq0, p.ddq, p.blend))
        if not pieces:
            raise ValueError(f"the path ends at s = {self.length:.6g}: nothing is left after s = {s:.6g}")
        keep = [k for k in range(1, len(wp) - 1) if at[k] - r[k] > s + 1e-9] + [len(wp) - 1]
        here = pieces[0].q0
        radii = np.concatenate(([0.0], r[keep]))
        radii[-1] = 0.0
        return BlendedPath(np.vstack([here, wp[keep]]), radii, tuple(pieces))

    def second_derivative(self, s) -> np.ndarray:
        _, idx = self._index(s)
        return np.stack([self.pieces[k].ddq for k in idx])

    def grid(self, step: float) -> PathGrid:
        """A TOPP grid with every piece boundary on it and steps <= `step`; at rest at the ends
        and at the corners that kept no blend."""
        s_pts, dq0, dq1, ddq, rest = [np.zeros(1)], [], [], [], [np.array([True])]
        for k, p in enumerate(self.pieces):
            n = max(1, int(np.ceil((p.s1 - p.s0) / step - 1e-9)))
            ss = np.linspace(p.s0, p.s1, n + 1)
            ss[0] = s_pts[-1][-1]  # the shared point, exactly
            _, dq = p.at(ss)
            if k > 0 and (not (self.pieces[k - 1].blend or p.blend) or not _tangent(self.pieces[k - 1], p)):
                rest[-1][-1] = True  # two lines meet, or any kink: a corner, at rest
            s_pts.append(ss[1:])
            dq0.append(dq[:-1])
            dq1.append(dq[1:])
            ddq.append(np.repeat(p.ddq[None], n, axis=0))
            rest.append(np.zeros(n, dtype=bool))
        rest[-1][-1] = True
        return PathGrid(
            np.concatenate(s_pts), np.concatenate(dq0), np.concatenate(dq1), np.concatenate(ddq), np.concatenate(rest)
        )


def _tangent(a: Piece, b: Piece) -> bool:
    """Whether piece b leaves where piece a ends in a's direction (no kink between them)."""
    end = a.dq0 + a.ddq * (a.s1 - a.s0)
    return bool(np.abs(end - b.dq0).max() <= 1e-6)


def build_path(waypoints_rad: np.ndarray, radii: np.ndarray) -> BlendedPath:
    wp = np.atleast_2d(np.asarray(waypoints_rad, dtype=float))
    n = len(wp)
    lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    dirs = np.diff(wp, axis=0) / np.maximum(lengths, 1e-300)[:, None]
    r = np.asarray(radii, dtype=float).copy()
    r[0] = r[-1] = 0.0
    pieces: list[Piece] = []
    s = 0.0
    zero = np.zeros(wp.shape[1])
    for k in range(n - 1):
        a = r[k]
        b = r[k + 1]
        if a > 0:  # the blend at waypoint k, before line k
            pieces.append(_blend(wp[k], dirs[k - 1], dirs[k], a, s))
            s += 2 * a
        line = lengths[k] - a - b
        if line > 1e-12:
            pieces.append(Piece(s, s + line, wp[k] + dirs[k] * a, dirs[k], zero, False))
            s += line
    return BlendedPath(wp, r, tuple(pieces))


def _blend(corner: np.ndarray, d0: np.ndarray, d1: np.ndarray, r: float, s0: float) -> Piece:
    """The blend of half-length r at a corner between unit directions d0 and d1, from s0."""
    return Piece(s0, s0 + 2 * r, corner - d0 * r, d0, (d1 - d0) / (2 * r), True)


def blend_piece(waypoints_rad: np.ndarray, k: int, r: float) -> Piece:
    """The blend of half-length r at interior waypoint k, on its own parameter [0, 2 r]."""
    wp = waypoints_rad
    d0 = (wp[k] - wp[k - 1]) / np.linalg.norm(wp[k] - wp[k - 1])
    d1 = (wp[k + 1] - wp[k]) / np.linalg.norm(wp[k + 1] - wp[k])
    return _blend(wp[k], d0, d1, r, 0.0)


def blend_corners(waypoints_rad: np.ndarray, certify, corner_ok=None) -> BlendedPath:
    """The largest blends that certify (`certify(piece) -> bool`), halving each until it does.
    `corner_ok(k, piece) -> bool`, when given, is asked first at via point k (the pick cycle's
    Cartesian stretches: daemon.core.cycle_flow): a blend it refuses is halved too."""
    wp = np.atleast_2d(np.asarray(waypoints_rad, dtype=float))
    n = len(wp)
    lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    radii = np.zeros(n)
    for k in range(1, n - 1):
        r = 0.5 * min(lengths[k - 1], lengths[k]) * (1 - 1e-9)
        for _ in range(_HALVINGS + 1):
            if r < _MIN_RADIUS:
                r = 0.0
                break
            piece = blend_piece(wp, k, r)
            if (corner_ok is None or corner_ok(k, piece)) and certify(piece):
                break
            r *= 0.5
        else:
            r = 0.0
        radii[k] = r
    return build_path(wp, radii)


@dataclass(frozen=True)
class CurveSegment:
    """The whole smooth motion, as the one segment of its trajectory: the executor streams it
    from its table, a program-mode controller runs it as one motion through its points."""

    path: BlendedPath
    timing: PathTiming
    lower_bound_s: float  # max_i t_{i,f} from start to goal (eq. 13): no path is faster
    peak_velocity_rad_s: np.ndarray  # per joint, over dense samples
    peak_acceleration_rad_s2: np.ndarray
    amax_rad_s2: np.ndarray  # the bounds it was timed with (a stop on the path uses them)
    profile: str = "smooth"
    limiting_joint: int = -1
    line_cost_s: float = 0.0

    @property
    def start_rad(self) -> np.ndarray:
        return self.path.waypoints_rad[0]

    @property
    def end_rad(self) -> np.ndarray:
        return self.path.waypoints_rad[-1]

    @property
    def delta_rad(self) -> np.ndarray:
        return self.end_rad - self.start_rad

    @property
    def duration_s(self) -> float:
        return self.timing.duration_s

    def sample_q(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q, q', q'' at times t, and the path parameter s and s' there (vectorised)."""
        s, sd, sdd = self.timing.at(t_s)
        q, dq = self.path.evaluate(s)
        ddq = self.path.second_derivative(s)
        return q, dq * sd[:, None], dq * sdd[:, None] + ddq * (sd * sd)[:, None], s, sd


@dataclass(frozen=True)
class SmoothTrajectory:
    """A timed smooth path: the same interface as daemon.core.timing.Trajectory (one segment)."""

    waypoints_rad: np.ndarray  # the planner's polygon (start, via points, goal)
    segments: tuple[CurveSegment, ...]
    settle_s: float
    start_times_s: np.ndarray
    kind = MotionKind.SMOOTH  # mk2spec.motion.Motion

    @property
    def motion_time_s(self) -> float:
        return self.segments[0].duration_s

    @property
    def stops(self) -> tuple[int, ...]:
        return self.segments[0].path.stops

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd, _, _ = self.segments[0].sample_q(t_s)
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        outside = (t < 0) | (t >= self.motion_time_s)
        qd[outside] = 0.0
        qdd[outside] = 0.0
        return q, qd, qdd


def time_smooth(
    path: BlendedPath,
    velocity_max,
    acceleration_max,
    settle_s: float,
    step: float = 0.01,
    arrival=None,
    x0: float = 0.0,
    brake_amax=None,
):
    """The time-optimal parameterisation of a blended path (daemon.core.topp) as a trajectory;
    with `arrival` (the robot profile's) its end at the drive's arrival bounds. From rest, or
    from s'^2 = `x0` (a motion under way, re-timed: daemon.core.retime), braking at `brake_amax`
    (the joints' own bounds, also the stop's on this path) where it is faster than these allow."""
    from daemon.core.timing import joint_minimum_times
    from daemon.core.topp import parameterize

    grid = path.grid(step)
    timing = parameterize(grid, velocity_max, acceleration_max, arrival, x0, brake_amax)
    # Peaks per joint: on each interval velocity and acceleration are extreme at its ends (topp).
    sq, u = np.sqrt(timing.x), timing.u[:, None]
    v = np.maximum(np.abs(grid.dq_start) * sq[:-1, None], np.abs(grid.dq_end) * sq[1:, None]).max(axis=0)
    a_start = grid.dq_start * u + grid.ddq * timing.x[:-1, None]
    a_end = grid.dq_end * u + grid.ddq * timing.x[1:, None]
    a = np.maximum(np.abs(a_start), np.abs(a_end)).max(axis=0)
    wp = path.waypoints_rad
    bound = float(joint_minimum_times(wp[-1] - wp[0], velocity_max, acceleration_max).final_s.max())
    bounds = np.asarray(acceleration_max if brake_amax is None else brake_amax, dtype=float)
    seg = CurveSegment(path, timing, bound, v, a, bounds)
    return SmoothTrajectory(wp, (seg,), float(settle_s), np.zeros(1))
