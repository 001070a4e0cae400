"""Plan a pick: target -> goal configuration -> collision-free lines -> near minimum-time motion.

This is the Python API behind `pickctl plan` (and, later, the daemon's planning worker):

    planner = PickPlanner(default_profile(), default_scene())
    plan = planner.plan(start_rad, FruitTarget("tomato-1"), seed=0)
    plan.trajectory.motion_time_s, plan.trajectory.sample(t)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from daemon.core.collision import DEFAULT_MARGIN_M, CollisionWorld
from daemon.core.escape import Escape, find_escape
from daemon.core.line_validator import Curve, MotionValidator
from daemon.core.monitor import curves_ahead
from daemon.core.plan import (
    AcaSettings,
    AriadnesClew,
    Experience,
    JointSpace,
    PlannerResult,
    distribute_free_joints,
    remove_waypoints,
    tighten_via_points,
)
from daemon.core.scene import Fruit, Scene
from daemon.core.smooth import SmoothTrajectory, blend_corners, build_path, time_smooth
from daemon.core.timing import Trajectory, direct_lower_bound_s, time_path
from daemon.core.topp import parameterize
from mk2spec.errors import InputError, InvalidConfigurationError, NoPathError
from mk2spec.robot.kinematics import PickerIk
from mk2spec.robot.profile import RobotProfile


@dataclass(frozen=True)
class JointTarget:
    q_rad: np.ndarray


@dataclass(frozen=True)
class CartesianTarget:
    tcp_m: tuple[float, float, float]
    approach: tuple[float, float, float] | None = None  # default: horizontal, away from the base
    roll_rad: float = 0.0
    label: str = "target"


@dataclass(frozen=True)
class FruitTarget:
    name: str
    approach: tuple[float, float, float] | None = None
    roll_rad: float = 0.0


Target = JointTarget | CartesianTarget | FruitTarget

_PULLS = (0.5, 0.25, 0.125)  # via-point pulls tried for smooth motions
_GOALS_KEPT = 256  # targets whose IK solutions a planner keeps


@dataclass(frozen=True)
class Optimization:
    """What spending planning on motion time bought (PickPlanner._optimize)."""

    first_solution_s: float  # wall time to the first certified answer (IK, search, post-processing, fcl)
    first_motion_time_s: float  # that answer's motion time
    rounds: int  # further answers tried
    best_motion_time_s: tuple[float, ...]  # the best motion time after the first answer and each round


@dataclass(frozen=True)
class PickPlan:
    start_rad: np.ndarray
    goal_rad: np.ndarray
    trajectory: Trajectory
    planning_time_s: float  # IK, goal choice, planner, waypoint removal and tightening, optimization
    timing_time_s: float  # the paper's section 2 on the final path
    landmarks: int
    line_checks: int
    raw_waypoints: int  # before waypoint removal
    scene_name: str = ""
    notes: tuple[str, ...] = field(default=())
    motion: str = "stops"  # "smooth": blended and timed along the path (daemon.core.smooth); "stops": the paper's
    optimization: Optimization | None = None

    @property
    def waypoints_rad(self) -> np.ndarray:
        return self.trajectory.waypoints_rad


def compile_hot_paths(validator: MotionValidator) -> None:
    """Run every compiled kernel once: a configuration's distances (the search's landmarks), the
    line certificate and the TOPP passes. numba compiles them on a machine's first run (seconds;
    a fresh install's first plan charged ~2.8 s CPU of its 2 s budget to them) and loads them from
    its cache later (milliseconds): either way before a plan's budget starts."""
    q = validator.profile.home_rad
    validator.keeps_margin(q)
    validator.check(q, q + 1e-3)
    build = build_path(np.stack([q, q + 1e-3, q + 2e-3]), np.array([0.0, 1e-4, 0.0])).grid(1e-3)
    p = validator.profile
    parameterize(build, p.velocity_max_rad_s, p.acceleration_max_rad_s2)


class PickPlanner:
    """The scene's collision world, built once, and everything that plans in it."""

    def __init__(
        self,
        profile: RobotProfile,
        scene: Scene,
        margin_m: float = DEFAULT_MARGIN_M,
        settings: AcaSettings = AcaSettings(),
        fruit_obstacles: tuple[Fruit, ...] = (),
        attached: Fruit | None = None,
        reuse: bool = True,
    ):
        """`fruit_obstacles` and `attached`: the pick cycle's worlds (daemon.core.collision).
        `reuse`: answer later queries from the lines of earlier ones where they connect
        (daemon.core.plan.experience); False: every query searches afresh."""
        self.profile = profile
        self.scene = scene
        self.world = CollisionWorld(profile, scene, margin_m, fruit_obstacles, attached)
        self.validator = MotionValidator(self.world)  # the compiled kernel: the search's hot path
        # python-fcl re-certifies every returned path (to its GJK's precision, 10 um)
        self.reference = MotionValidator(self.world, "fcl", tolerance_m=1e-5)
        compile_hot_paths(self.validator)  # compiled (or loaded) now, not in a plan's budget
        self.space = JointSpace.for_robot(
            profile.position_min_rad, profile.position_max_rad, profile.velocity_max_rad_s, self.world.rho
        )
        self.ik = PickerIk(self.world.kin)
        self.settings = settings
        # Reuse across the queries of this world (the scene does not change under a planner: a
        # new scene or fruit set is a new planner): each target's valid IK solutions.
        self._goals: dict[CartesianTarget | FruitTarget, np.ndarray] = {}
        # ... and the certified lines of its answers
        self.experience = Experience(self.space) if reuse else None

    def _time(self, waypoints: np.ndarray) -> Trajectory:
        p = self.profile
        return time_path(waypoints, p.velocity_max_rad_s, p.acceleration_max_rad_s2, p.settle_time_s, p.arrival)

    def direct_time_s(self, a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
        """Single-joint minimum times max_i t_{i,f} (eq. 13) from a to each row of b, each
        joint ending at the drive's arrival (the profile's) as a motion does."""
        p = self.profile
        delta = np.atleast_2d(b_rad) - a_rad
        return direct_lower_bound_s(delta, p.velocity_max_rad_s, p.acceleration_max_rad_s2, p.arrival)

    def goal_for(self, start_rad: np.ndarray, target: Target) -> np.ndarray:
        """The goal configuration: a joint target as given, else the valid IK solution nearest the start."""
        if isinstance(target, JointTarget):
            goal = np.asarray(target.q_rad, dtype=float)
            if goal.shape != (self.profile.dof,):
                raise InputError(
                    f"goal: expected {self.profile.dof} joint values, got {goal.shape[0] if goal.ndim else 0}"
                )
            self.world.require_valid(goal, "goal")
            return goal
        try:
            candidates = self._goals.get(target)
            keep = True
        except TypeError:  # an approach given as a list or an array: not a key
            candidates, keep = None, False
        if candidates is None:
            candidates = self._valid_ik(target)
            if keep:
                if len(self._goals) >= _GOALS_KEPT:
                    self._goals.pop(next(iter(self._goals)))
                self._goals[target] = candidates
        return candidates[int(np.argmin(self.direct_time_s(start_rad, candidates)))]

    def _valid_ik(self, target: CartesianTarget | FruitTarget) -> np.ndarray:
        """The target's IK solutions clear of everything in this world (n, dof); raises
        InvalidConfigurationError naming what blocks each when none is."""
        if isinstance(target, FruitTarget):
            fruit = self.scene.fruit(target.name)
            target = CartesianTarget(fruit.position_m, target.approach, target.roll_rad, f"fruit {fruit.name!r}")
        solutions = self.ik.solve(target.tcp_m, target.approach, target.roll_rad)
        valid, blocked = [], []
        for sol in solutions:
            # the kernel first (its distances are lower bounds), fcl to confirm and name a contact
            contact = None if self.validator.keeps_margin(sol.q_rad) else self.world.contact(sol.q_rad)
            if contact is None:
                valid.append(sol.q_rad)
            else:
                blocked.append(f"{sol.arm} arm, elbow {sol.elbow}: {contact.describe()}")
        if not valid:
            xyz = ", ".join(f"{v:.3f}" for v in target.tcp_m)
            raise InvalidConfigurationError(
                f"goal for {target.label} at [{xyz}] m is in collision in every "
                f"arm configuration: " + "; ".join(blocked)
            )
        return np.stack(valid)

    def plan_lines(self, waypoints_rad: np.ndarray) -> PickPlan:
        """Time a given path of straight lines (no search) after certifying every line in this
        world (eq. 10); NoPathError names the line and what blocks it."""
        t0 = time.perf_counter()
        wp = np.atleast_2d(np.asarray(waypoints_rad, dtype=float))
        for k, q in enumerate(wp):
            self.world.require_valid(q, f"waypoint {k + 1}")
        for k in range(len(wp) - 1):
            check = self.reference.check(wp[k], wp[k + 1])  # few lines, given: the reference checks them
            if not check.free:
                raise NoPathError(
                    f"line {k + 1} of {len(wp) - 1} is blocked at {check.lambda_contact:.2f} of its length: "
                    f"{check.contact.describe()}"
                )
        planning = time.perf_counter() - t0
        t1 = time.perf_counter()
        trajectory = self._time(wp)
        return PickPlan(
            wp[0], wp[-1], trajectory, planning, time.perf_counter() - t1, 0, len(wp) - 1, len(wp), self.scene.name
        )

    def flow(self, waypoints_rad: np.ndarray, corner_ok=None) -> PickPlan:
        """A given polygon of lines certified in this world (the pick cycle's motions put end to
        end: daemon.core.cycle_flow) with its corners blended where the blends certify and
        `corner_ok(k, piece)` allows, timed in minimum time along it (daemon.core.topp, eqs. 4-8
        on the path) and re-certified with fcl: the arm stops at its end only (and at a corner
        no blend certified)."""
        t0 = time.perf_counter()
        wp = np.atleast_2d(np.asarray(waypoints_rad, dtype=float))
        p = self.profile
        blended = blend_corners(wp, lambda piece: self.validator.curve_is_free(Curve.of_piece(piece)), corner_ok)
        t1 = time.perf_counter()
        trajectory = time_smooth(
            blended, p.velocity_max_rad_s, p.acceleration_max_rad_s2, p.settle_time_s, arrival=p.arrival
        )
        timing = time.perf_counter() - t1
        self._recertify(trajectory)
        notes = []
        if blended.stops:
            where = ", ".join(str(k + 1) for k in blended.stops)
            notes.append(f"no blend certified at via point(s) {where}: the arm stops there")
        planning = time.perf_counter() - t0 - timing
        n = len(wp)
        return PickPlan(
            wp[0], wp[-1], trajectory, planning, timing, 0, n - 1, n, self.scene.name, tuple(notes), "smooth"
        )

    def _smooth_time_estimate(self, path: np.ndarray) -> float:
        """The smooth motion time with the widest blends (not certified) on a coarse grid: a
        cost for placing via points (the final motion is certified and timed finely)."""
        lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
        radii = np.concatenate([[0.0], 0.5 * np.minimum(lengths[:-1], lengths[1:]) * (1 - 1e-9), [0.0]])
        p = self.profile
        return parameterize(
            build_path(path, radii).grid(0.02), p.velocity_max_rad_s, p.acceleration_max_rad_s2
        ).duration_s

    def _escaped(self, start: np.ndarray, escape: Escape, cand: _Candidate, motion: str) -> _Candidate:
        """The candidate from the escape's end with the escape line before it, timed again."""
        path = np.vstack([start, cand.path])
        if motion == "smooth":
            trajectory, kind, notes = self.smooth(path)
        else:
            trajectory, kind, notes = self._time(path), "stops", []
        mm = escape.clearance_m * 1e3
        note = (
            f"escape: the start is inside the margin ({escape.nearest}); line 1 leads out, certified to its {mm:.1f} mm"
        )
        return replace(cand, path=path, trajectory=trajectory, motion=kind, notes=(note, *notes))

    def _recertify(self, trajectory, escape: Escape | None = None) -> None:
        """Every line and blend of a returned motion proved free again with python-fcl, the
        reference the kernel is tested against: the kernel's certificate of each (its samples and
        the constraints evaluated at each) checked with fcl's distances (against a cloud's OcTree:
        that each distance the kernel claimed is kept, fcl's collision of the swollen capsule).
        The kernel's distances are lower bounds, so what it certifies, fcl certifies too; a
        failure here is a bug, and no path leaves with it."""
        # A blended path's straight pieces are parts of the polygon's lines: the whole lines are
        # what the planner certified (a part's ends need not keep the full margin, the line's do).
        for what, curve in curves_ahead(trajectory):
            validator, reference = self.validator, self.reference
            if escape is not None and what == "line 1":  # to the start's own clearance (daemon.core.escape)
                validator = MotionValidator(self.world, margin_m=escape.clearance_m)
                reference = MotionValidator(self.world, "fcl", tolerance_m=1e-5, margin_m=escape.clearance_m)
            check, lams, used, claimed = validator.claimed_certificate(curve)
            if check.free:
                check = reference.confirm(curve, lams, used, claimed)
            if not check.free:
                raise NoPathError(f"re-certification with fcl failed on {what}: {check.contact.describe()}")

    def smooth(self, path: np.ndarray) -> tuple[Trajectory | SmoothTrajectory, str, list[str]]:
        """The path with its corners blended where the blends certify, timed along it; the
        stopping trajectory instead when it is not faster (a single line is the same either way)."""
        stops = self._time(path)
        if len(path) <= 2:
            return stops, "smooth", []
        p = self.profile
        blended = blend_corners(path, lambda piece: self.validator.curve_is_free(Curve.of_piece(piece)))
        smooth = time_smooth(
            blended, p.velocity_max_rad_s, p.acceleration_max_rad_s2, p.settle_time_s, arrival=p.arrival
        )
        notes = []
        if blended.stops:
            notes.append(
                f"no blend certified at via point(s) {', '.join(str(k + 1) for k in blended.stops)}: "
                "the arm stops there"
            )
        if smooth.motion_time_s > stops.motion_time_s:
            return stops, "stops", notes + ["the smoothed path was not faster than stopping: the arm stops"]
        return smooth, "smooth", notes

    def _route(self, start: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray | None, int]:
        """A path through the lines of earlier answers (None without one), and its line checks.
        The direct line first, as Ariadne's Clew's SEARCH would: when it is free it is the answer."""
        checks = 0

        def is_free(a, b):
            nonlocal checks
            checks += 1
            return self.validator.is_free(a, b)

        if is_free(start, goal):
            return np.stack([start, goal]), checks
        return self.experience.route(start, goal, is_free), checks

    def _candidate(
        self, start: np.ndarray, goal: np.ndarray, seed, motion: str, settings: AcaSettings, reuse: bool = False
    ) -> _Candidate:
        """One answer: a route through earlier answers (`reuse`, where one connects), else
        Ariadne's Clew with this seed; its path post-processed and timed."""
        if np.allclose(start, goal, atol=1e-12):
            raw = np.stack([start])
            path, landmarks, checks = raw, 0, 0
        else:
            route, route_checks = None, 0
            if reuse and self.experience is not None and self.experience.n:
                route, route_checks = self._route(start, goal)
            if route is not None:
                result = PlannerResult(route, 1 if len(route) == 2 else 0, route_checks, 0.0)
            else:
                # the search tries the direct line again: known blocked here, one check (~0.1 ms)
                result = AriadnesClew(self.space, self.validator, settings).solve(start, goal, seed)
                result = replace(result, line_checks=result.line_checks + route_checks)
            raw = result.path_rad
            motion_time = lambda wp: self._time(wp).motion_time_s  # noqa: E731
            path = remove_waypoints(raw, self.validator)
            if len(path) > 2:
                path = remove_waypoints(tighten_via_points(path, self.validator, motion_time), self.validator)
            path = distribute_free_joints(path, self.space.free_joints, motion_time)
            if motion == "smooth" and len(path) > 2:
                # The via points were placed for a motion that stops at them; a smooth one gains
                # from pulling them in further: the same search, with the smooth time as its cost.
                path = tighten_via_points(path, self.validator, self._smooth_time_estimate, passes=2, pulls=_PULLS)
            landmarks, checks = result.landmarks, result.line_checks
        t1 = time.perf_counter()
        if motion == "smooth":
            trajectory, kind, notes = self.smooth(path)
        else:
            trajectory, kind, notes = self._time(path), "stops", []
        return _Candidate(path, len(raw), landmarks, checks, trajectory, kind, tuple(notes), time.perf_counter() - t1)

    def _optimize(self, start, goal, seed: int, motion: str, first: _Candidate, c0: float, t0: float):
        """Spend planning on motion time while it pays: more answers from other seeds (Ariadne's
        Clew is a random search; its answers differ by far more than post-processing recovers),
        the fastest kept. Rounds stop at `optimize_rounds`, when the last `optimize_window`
        rounds together saved less than `optimize_min_gain_s` each (deterministic: the answer
        depends on the seed, not on the machine), or at the CPU cap `optimize_s` (and the
        wall-clock limit). Returns (best, rounds, [best motion time after each round])."""
        s = self.settings
        best, history = first, [first.trajectory.motion_time_s]
        wall_limit = math.inf if s.wall_limit_s is None else s.wall_limit_s
        for k in range(1, s.optimize_rounds + 1):
            spent = time.thread_time() - c0
            if spent >= s.optimize_s or time.perf_counter() - t0 >= wall_limit:
                break
            left = replace(s, time_budget_s=min(s.time_budget_s, s.optimize_s - spent))
            try:
                cand = self._candidate(start, goal, [seed, k], motion, left)
            except NoPathError:
                cand = None
            if cand is not None and cand.trajectory.motion_time_s < best.trajectory.motion_time_s - 1e-9:
                best = cand
            history.append(best.trajectory.motion_time_s)
            w = s.optimize_window
            if k >= w and history[-1 - w] - history[-1] < w * s.optimize_min_gain_s:
                break
        return best, len(history) - 1, history

    def plan(self, start_rad, target: Target, seed: int = 0, motion: str = "smooth") -> PickPlan:
        """Plan and time a pick; raises InputError, InvalidConfigurationError or NoPathError.
        `motion`: "smooth" (the default: corners blended, timed along the path) or "stops".
        The first certified answer, then (settings.optimize_*) faster ones while they pay."""
        if motion not in ("smooth", "stops"):
            raise InputError(f"motion: {motion!r} is not one of smooth, stops")
        t0 = time.perf_counter()
        start = np.asarray(start_rad, dtype=float)
        if start.shape != (self.profile.dof,) or not np.all(np.isfinite(start)):
            raise InputError(f"start: expected {self.profile.dof} finite joint values, got {start.tolist()}")
        escape = find_escape(self.world, self.validator, start)  # None: the start keeps the margin
        origin = start if escape is None else escape.end_rad
        goal = self.goal_for(origin, target)
        first = self._candidate(origin, goal, seed, motion, self.settings, reuse=True)
        self._recertify(first.trajectory)
        first_s = time.perf_counter() - t0
        best, rounds, history = first, 0, [first.trajectory.motion_time_s]
        if len(first.path) > 2 and self.settings.optimize_rounds > 0:  # a single line is already the fastest
            c1 = time.thread_time()
            best, rounds, history = self._optimize(origin, goal, seed, motion, first, c1, t0)
            if best is not first:
                self._recertify(best.trajectory)
        if self.experience is not None:
            self.experience.add_path(best.path)  # certified (and re-certified with fcl): later queries may use it
        if escape is not None:  # the escape line first (not in the experience: not the full margin)
            best = self._escaped(start, escape, best, motion)
            self._recertify(best.trajectory, escape)
        notes = list(best.notes)
        for k, seg in enumerate(best.trajectory.segments):
            if seg.line_cost_s > 1e-9:
                notes.append(
                    f"segment {k + 1}: staying on the line costs {seg.line_cost_s * 1000:.1f} ms "
                    f"(eq. 23 fails: scaled bounds would exceed a joint's own)"
                )
        return PickPlan(
            start,
            goal,
            best.trajectory,
            time.perf_counter() - t0 - best.timing_s,
            best.timing_s,
            best.landmarks,
            best.line_checks,
            best.raw_waypoints,
            self.scene.name,
            tuple(notes),
            best.motion,
            Optimization(first_s, first.trajectory.motion_time_s, rounds, tuple(history)),
        )


@dataclass(frozen=True)
class _Candidate:
    path: np.ndarray  # the certified polygon
    raw_waypoints: int
    landmarks: int
    line_checks: int
    trajectory: Trajectory | SmoothTrajectory
    motion: str
    notes: tuple[str, ...]
    timing_s: float


def degrees(q_rad) -> list[float]:
    return [round(math.degrees(v), 6) for v in np.asarray(q_rad, dtype=float)]
