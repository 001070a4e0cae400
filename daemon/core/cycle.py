"""The pick cycle: approach, grasp, detach, retreat, drop, for every fruit of a plant.

One fruit, in execution order (each motion planned and timed by the existing pipeline: the
paper's lines (eq. 10) timed by eqs. 11-23, the arm stopping at each via point):

    transfer  current pose -> pre-grasp (`standoff_m` back along the approach)
    approach  pre-grasp -> grasp, the TCP within `tcp_tolerance_m` of the straight Cartesian line
    close     the gripper closes on the fruit
    detach    twist the gripper's roll joint (`twist_deg`) or pull back along the approach (`pull_m`)
    retreat   back out to the pre-grasp along the same Cartesian line, the fruit attached
    to-drop   pre-grasp -> drop pose over the crate, the fruit attached
    open      the gripper opens: the fruit falls into the crate

Worlds (daemon.core.collision): every fruit not yet picked, other than the one being picked, is
an obstacle; from the grasp to the drop the fruit is a ball attached at the TCP. The fruit being
picked is no obstacle for its own transfer and approach: at the default 8 cm standoff the
gripper at the pre-grasp is exactly one 10 mm margin from a 35 mm fruit.

The Cartesian tolerance is proved, not sampled: along a joint-space line the TCP moves at most
rho_tcp . |dq| (mk2spec.robot.bounds), so between grid points s apart it is within
rho_tcp . |dq| s / 2 of one of them; the deviation bound is the grid's worst plus that. A line
whose bound exceeds the tolerance is split at the Cartesian midpoint (IK on the same branch).

Many fruits: the order minimises the estimated cycle time (daemon.core.ordering) from the
straight-line lower bounds (eq. 13 per motion, the gripper's times, the drop trips); each fruit
is then planned for real from where the previous one ended. A fruit whose plan fails is tried
once more after the others (a neighbour may have been in the way); a fruit that cannot be
picked (unreachable, blocked, no path) is skipped with its reason and the others continue.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from daemon.core.collision import DEFAULT_MARGIN_M, with_attached
from daemon.core.cycle_flow import Stretch, StretchCorners, join, line_deviation_m
from daemon.core.ordering import best_order
from daemon.core.pick import CartesianTarget, JointTarget, PickPlan, PickPlanner
from daemon.core.plan import AcaSettings
from daemon.core.scene import Fruit, Scene
from mk2spec.errors import InputError, PickdError
from mk2spec.robot.bounds import displacement_radii
from mk2spec.robot.profile import RobotProfile

MOTION_KINDS = ("transfer", "approach", "retreat", "to-drop")
ACTION_KINDS = ("close", "detach", "open")
DETACH_MODES = ("twist", "pull")
_SPLIT_DEPTH = 6  # a Cartesian line is split at most this deep (64 pieces)


@dataclass(frozen=True)
class CycleSettings:
    standoff_m: float = 0.08
    tcp_tolerance_m: float = 0.005
    # "pull": 3 cm back along the approach, 0.4 s. "twist": the MK2's roll joint accelerates at
    # only 100 deg/s^2 (Table 2), so a 90 deg twist alone takes 1.9 s.
    detach: str = "pull"
    twist_deg: float = 90.0
    pull_m: float = 0.03
    close_time_s: float = 0.25  # the gripper's, for the computed cycle (the HAL reports the real one)
    open_time_s: float = 0.15
    # Flow (daemon.core.cycle_flow): the arm stops only at the grasp and at the drop; the approach's
    # last straight_m (and the retreat's first) stays a straight line. False: every motion of its
    # own, stopping at its end (the paper's way).
    flow: bool = True
    straight_m: float = 0.05

    def __post_init__(self) -> None:
        positive = {
            "standoff_m": (self.standoff_m, 0.5),
            "tcp_tolerance_m": (self.tcp_tolerance_m, 0.1),
            "twist_deg": (self.twist_deg, 180.0),
            "pull_m": (self.pull_m, 0.2),
            "close_time_s": (self.close_time_s, 10.0),
            "open_time_s": (self.open_time_s, 10.0),
            "straight_m": (self.straight_m, 0.5),
        }
        for name, (value, limit) in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= limit):
                raise InputError(f"cycle.{name}: expected a number in (0, {limit}], got {value!r}")
        if self.detach not in DETACH_MODES:
            raise InputError(f"cycle.detach: {self.detach!r} is not one of {', '.join(DETACH_MODES)}")
        if self.detach == "pull" and self.pull_m >= self.standoff_m:
            raise InputError(f"cycle.pull_m: {self.pull_m} m must be less than standoff_m {self.standoff_m} m")
        if self.straight_m > self.standoff_m:
            raise InputError(f"cycle.straight_m: {self.straight_m} m must be at most standoff_m {self.standoff_m} m")
        if not isinstance(self.flow, bool):
            raise InputError(f"cycle.flow: expected true or false, got {self.flow!r}")


@dataclass(frozen=True)
class CycleMotion:
    """A motion of the cycle. The arm stops at its end, and settles there as at every via point
    (the paper's ~0.2 s, section 3) before the next step: its duration counts that settle."""

    fruit: str
    kind: str  # MOTION_KINDS, or flowing ones joined by "+" ("transfer+approach")
    plan: PickPlan
    # The straight Cartesian stretch it contains (a flowing motion's approach or retreat), for
    # whoever checks the promise (the tests, `pickctl plan --cycle --json`).
    stretch: Stretch | None = None

    @property
    def duration_s(self) -> float:
        traj = self.plan.trajectory
        return traj.motion_time_s + (traj.settle_s if traj.segments else 0.0)


@dataclass(frozen=True)
class CycleAction:
    fruit: str
    kind: str  # ACTION_KINDS
    duration_s: float
    plan: PickPlan | None = None  # detach: the arm's own motion (twist or pull)


Step = CycleMotion | CycleAction


@dataclass(frozen=True)
class FruitCycle:
    """One fruit's steps in execution order, planned from `start_rad`."""

    fruit: str
    start_rad: np.ndarray
    steps: tuple[Step, ...]
    planning_time_s: float
    max_tcp_deviation_m: float  # the proved bound over the approach and the retreat
    # No faster cycle of this fruit exists (obstacles ignored): eq. 13's direct bound between the
    # poses where the arm must be still (its start, the grasp, a twist's end, the drop), the
    # gripper's times and the settles at the grasp and at the drop.
    lower_bound_s: float = 0.0

    @property
    def end_rad(self) -> np.ndarray:
        motions = [s.plan for s in self.steps if s.plan is not None]
        return motions[-1].goal_rad

    @property
    def time_s(self) -> float:
        return float(sum(s.duration_s for s in self.steps))

    @property
    def motions(self) -> tuple[CycleMotion, ...]:
        return tuple(s for s in self.steps if isinstance(s, CycleMotion))

    @property
    def actions(self) -> tuple[CycleAction, ...]:
        return tuple(s for s in self.steps if isinstance(s, CycleAction))


@dataclass(frozen=True)
class Skipped:
    fruit: str
    reason: str


@dataclass(frozen=True)
class CyclePlan:
    fruits: tuple[FruitCycle, ...]  # in pick order
    skipped: tuple[Skipped, ...]
    planning_time_s: float  # ordering and every fruit's plans
    estimate_s: float = 0.0  # the order's lower-bound estimate of the cycle
    notes: tuple[str, ...] = field(default=())

    @property
    def sequence(self) -> tuple[str, ...]:
        return tuple(f.fruit for f in self.fruits)

    @property
    def cycle_time_s(self) -> float:
        return float(sum(f.time_s for f in self.fruits))

    @property
    def lower_bound_s(self) -> float:
        return float(sum(f.lower_bound_s for f in self.fruits))

    @property
    def seconds_per_fruit(self) -> float | None:
        return self.cycle_time_s / len(self.fruits) if self.fruits else None


def _stopping_s(plan: PickPlan) -> float:
    """A motion's time with its settle (the arm still at its end)."""
    return plan.trajectory.motion_time_s + plan.trajectory.settle_s


def _escaped(plan: PickPlan) -> bool:
    """Whether the motion leads out of the margin first (daemon.core.escape): its first line keeps
    only the start's clearance, which a joined motion's re-certification would not grant."""
    return any(n.startswith("escape:") for n in plan.notes)


class CycleError(PickdError):
    """A fruit cannot be picked (the reason is the skip reason)."""


@dataclass(frozen=True)
class FruitStart:
    """A fruit's steps up to its retreat, planned for one grasp: everything but the to-drop (the
    one motion of a fruit that searches long, up to ~0.15 s). The cycle's first fruit is planned
    so: the arm starts its transfer while the to-drop is planned (CyclePlanner.finish_fruit)."""

    fruit: str
    start_rad: np.ndarray
    transfer: PickPlan  # flowing: the transfer and the approach as one motion
    approach: PickPlan | None  # None when flowing
    detach: PickPlan | None  # flowing: the twist only (the pull is the retreat's first part)
    retreat: PickPlan  # flowing: its lines, joined with the to-drop's by finish_fruit
    max_tcp_deviation_m: float
    planning_time_s: float
    seed: int
    in_stretch: Stretch | None = None  # the approach's, in the flowing transfer
    out_stretch: Stretch | None = None  # the retreat's (indices in its own polygon)
    # Flowing: the approach backwards, the gripper open (the fruit no obstacle, as for the
    # approach): how an arm that went to the grasp before the to-drop planned gets back out to
    # the pre-grasp when the to-drop does not plan (daemon.runtime.cycle).
    back_out: PickPlan | None = None


@dataclass(frozen=True)
class _Grasp:
    """A grasp and its pre-grasp on one IK branch."""

    grasp_rad: np.ndarray
    pregrasp_rad: np.ndarray
    approach: np.ndarray  # the gripper axis at the grasp (unit)
    branch: str


class CyclePlanner:
    """Plans pick cycles in one scene; keeps a PickPlanner per world (fruits left, fruit attached)."""

    def __init__(
        self,
        profile: RobotProfile,
        scene: Scene,
        margin_m: float = DEFAULT_MARGIN_M,
        settings: AcaSettings = AcaSettings(),
        cycle: CycleSettings = CycleSettings(),
    ):
        self.profile, self.scene, self.margin_m, self.settings, self.cycle = profile, scene, margin_m, settings, cycle
        self._planners: OrderedDict[tuple, PickPlanner] = OrderedDict()
        # how far the TCP can move per rad of each joint: the row of a ball at the TCP
        probe = with_attached(profile, Fruit("tcp", (0.0, 0.0, 0.0), 1e-3))
        self._rho_tcp = displacement_radii(probe)[-1]
        base = self.planner((), None)
        self.kin, self.ik = base.world.kin, base.ik

    # --- worlds ------------------------------------------------------------------------------
    def planner(self, obstacle_fruits: tuple[str, ...], attached: str | None) -> PickPlanner:
        key = (tuple(sorted(obstacle_fruits)), attached)
        planner = self._planners.get(key)
        if planner is None:
            fruits = tuple(f for f in self.scene.fruits if f.name in key[0])
            grasped = self.scene.fruit(attached) if attached else None
            planner = PickPlanner(self.profile, self.scene, self.margin_m, self.settings, fruits, grasped)
            self._planners[key] = planner
            while len(self._planners) > 32:
                self._planners.popitem(last=False)
        else:
            self._planners.move_to_end(key)
        return planner

    # --- geometry ----------------------------------------------------------------------------
    def tcp_deviation_m(self, qa: np.ndarray, qb: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> float:
        """A proved upper bound on the TCP's distance from segment pa-pb along the joint line qa-qb."""
        return line_deviation_m(self.kin, self._rho_tcp, qa, qb, pa, pb)

    def stretch_corners(self, stretch: Stretch) -> StretchCorners:
        c = self.cycle
        return StretchCorners(self.kin, self._rho_tcp, stretch, c.tcp_tolerance_m, c.straight_m)

    def _ik_near(self, p: np.ndarray, approach: np.ndarray, near_rad: np.ndarray, branch: str | None) -> np.ndarray:
        sols = self.ik.solve(p, approach, float(near_rad[-1]))
        same = [s for s in sols if f"{s.arm}/{s.elbow}" == branch] or sols
        return min(same, key=lambda s: float(np.max(np.abs(s.q_rad - near_rad)))).q_rad

    def cartesian_line(
        self, qa: np.ndarray, qb: np.ndarray, pa: np.ndarray, pb: np.ndarray, approach: np.ndarray, branch: str
    ) -> tuple[np.ndarray, float]:
        """Joint waypoints from qa to qb whose TCP stays within the tolerance of segment pa-pb,
        and the proved deviation bound; CycleError when the tolerance cannot be met."""
        tol = self.cycle.tcp_tolerance_m

        def walk(qa, qb, pa, pb, depth):
            dev = self.tcp_deviation_m(qa, qb, pa, pb)
            if dev <= tol:
                return [qa, qb], dev
            if depth == 0:
                raise CycleError(
                    f"the TCP leaves the straight line by up to {dev * 1000:.1f} mm "
                    f"(tcp_tolerance {tol * 1000:.1f} mm) even in {2**_SPLIT_DEPTH} pieces"
                )
            pm = (pa + pb) / 2
            qm = self._ik_near(pm, approach, (qa + qb) / 2, branch)
            left, d1 = walk(qa, qm, pa, pm, depth - 1)
            right, d2 = walk(qm, qb, pm, pb, depth - 1)
            return left[:-1] + right, max(d1, d2)

        points, dev = walk(qa, qb, pa, pb, _SPLIT_DEPTH)
        return np.stack(points), dev

    def grasps(self, fruit: Fruit, near_rad: np.ndarray, left: tuple[str, ...]) -> list[_Grasp]:
        """Grasp and pre-grasp pairs, free in the approach world, nearest first."""
        free = self.planner(left, None).world
        carry = self.planner(left, fruit.name).world
        sols = self.ik.solve(fruit.position_m, fruit.approach, 0.0)  # UnreachableError says why not
        out, blocked = [], []
        for sol in sols:
            branch = f"{sol.arm}/{sol.elbow}"
            contact = free.contact(sol.q_rad) or carry.contact(sol.q_rad)
            if contact is not None:
                blocked.append(f"{branch}: grasp: {contact.describe()}")
                continue
            tcp, axis = self.kin.tcp(sol.q_rad)
            u = axis[0]
            try:
                pre = self._ik_near(tcp[0] - self.cycle.standoff_m * u, u, sol.q_rad, branch)
            except InputError as exc:
                blocked.append(f"{branch}: pre-grasp: {exc}")
                continue
            contact = free.contact(pre)
            if contact is not None or not self.profile.within_limits(pre):
                blocked.append(f"{branch}: pre-grasp: {contact.describe() if contact else 'joint limits'}")
                continue
            out.append(_Grasp(sol.q_rad, pre, u, branch))
        if not out:
            raise CycleError(f"no free grasp for fruit {fruit.name!r}: " + "; ".join(blocked))
        out.sort(key=lambda g: float(np.max(np.abs(g.pregrasp_rad - near_rad))))
        return out

    def drop_rad(self, near_rad: np.ndarray, fruit: str, left: tuple[str, ...]) -> np.ndarray:
        drop = self.scene.drop
        if drop is None:
            raise InputError(f"scene {self.scene.name!r} has no [drop]: where the gripper opens over the crate")
        return self.planner(left, fruit).goal_for(near_rad, CartesianTarget(drop.position_m, drop.approach))

    # --- one fruit ---------------------------------------------------------------------------
    def _detach(self, grasp: _Grasp, fruit: Fruit) -> np.ndarray:
        """The pose after the detach: the roll joint twisted (the side the limits allow), or pulled back."""
        q = grasp.grasp_rad.copy()
        if self.cycle.detach == "twist":
            twist = math.radians(self.cycle.twist_deg)
            for sign in (1.0, -1.0):
                cand = q.copy()
                cand[-1] += sign * twist
                if self.profile.within_limits(cand):
                    return cand
            raise CycleError(f"the roll joint cannot twist {self.cycle.twist_deg:g} deg either way within its limits")
        p = np.asarray(fruit.position_m) - self.cycle.pull_m * grasp.approach
        return self._ik_near(p, grasp.approach, q, grasp.branch)

    def plan_fruit(self, start_rad, fruit_name: str, left: tuple[str, ...], seed: int = 0) -> FruitCycle:
        """Every step of one fruit from `start_rad`; `left`: the other fruits still on the plant.
        CycleError (or another PickdError) with the reason when it cannot be picked."""
        return self._plan_grasps(start_rad, fruit_name, left, seed, whole=True)

    def plan_fruit_start(self, start_rad, fruit_name: str, left: tuple[str, ...], seed: int = 0) -> FruitStart:
        """The fruit's steps up to its retreat for the first grasp they plan for (the grasps in the
        order plan_fruit tries them); finish_fruit plans the rest. CycleError as plan_fruit."""
        return self._plan_grasps(start_rad, fruit_name, left, seed, whole=False)

    def finish_fruit(self, start: FruitStart, left: tuple[str, ...]) -> FruitCycle:
        """The rest of a fruit begun with plan_fruit_start (the to-drop, the fruit attached): the
        same FruitCycle plan_fruit gives when this grasp is the first that plans whole. CycleError
        (or another PickdError) when the to-drop does not plan from this grasp."""
        others = tuple(n for n in left if n != start.fruit)
        try:
            return self._finish(start, others)
        except PickdError as exc:
            raise CycleError(f"fruit {start.fruit!r}: {exc}") from None

    def _plan_grasps(self, start_rad, fruit_name: str, left: tuple[str, ...], seed: int, whole: bool):
        t0 = time.perf_counter()
        start = np.asarray(start_rad, dtype=float)
        fruit = self.scene.fruit(fruit_name)
        others = tuple(n for n in left if n != fruit_name)
        free, carry = self.planner(others, None), self.planner(others, fruit_name)
        errors = []
        for grasp in self.grasps(fruit, start, others):
            try:
                begun = self._plan_start(start, fruit, grasp, free, carry, seed, t0)
                return self._finish(begun, others) if whole else begun
            except PickdError as exc:
                errors.append(f"{grasp.branch}: {exc}")
        raise CycleError(f"fruit {fruit_name!r}: " + "; ".join(errors))

    def _plan_start(self, start, fruit, grasp, free, carry, seed, t0) -> FruitStart:
        c = self.cycle
        p_grasp = np.asarray(self.kin.tcp(grasp.grasp_rad)[0][0])
        p_pre = p_grasp - c.standoff_m * grasp.approach
        path, dev_in = self.cartesian_line(
            grasp.pregrasp_rad, grasp.grasp_rad, p_pre, p_grasp, grasp.approach, grasp.branch
        )
        approach = free.plan_lines(path)
        detached = self._detach(grasp, fruit)
        pre_out = self._ik_near(p_pre, grasp.approach, grasp.pregrasp_rad, grasp.branch)
        flow = c.flow
        if c.detach == "twist":
            back = path[::-1].copy()
            back[:, -1] += detached[-1] - grasp.grasp_rad[-1]
            dev_out, p_from = dev_in, p_grasp
        elif flow:  # the pull is the retreat's first part
            back, dev_out = self.cartesian_line(grasp.grasp_rad, pre_out, p_grasp, p_pre, grasp.approach, grasp.branch)
            p_from = p_grasp
        else:
            p_from = p_grasp - c.pull_m * grasp.approach
            back, dev_out = self.cartesian_line(detached, pre_out, p_from, p_pre, grasp.approach, grasp.branch)
        detach = None if flow and c.detach == "pull" else carry.plan_lines(np.stack([grasp.grasp_rad, detached]))
        retreat = carry.plan_lines(back)
        transfer = free.plan(start, JointTarget(grasp.pregrasp_rad), seed)
        in_stretch = out_stretch = back_out = None
        if flow and not _escaped(transfer):  # an escape line keeps only the start's clearance: not joined
            polygon, (_, at) = join(transfer.waypoints_rad, path)
            in_stretch = Stretch(at, len(polygon) - 1, p_pre, p_grasp, p_grasp)
            corners = self.stretch_corners(in_stretch)
            transfer = free.flow(polygon, corners)
            dev_in = max(dev_in, corners.max_deviation_m)
            approach, back_out = None, free.plan_lines(path[::-1])
        if flow:
            out_stretch = Stretch(0, len(back) - 1, p_from, p_pre, p_grasp)
        dev = max(dev_in, dev_out)
        return FruitStart(
            fruit.name,
            start,
            transfer,
            approach,
            detach,
            retreat,
            dev,
            time.perf_counter() - t0,
            seed,
            in_stretch,
            out_stretch,
            back_out,
        )

    def _finish(self, begun: FruitStart, others: tuple[str, ...]) -> FruitCycle:
        t0 = time.perf_counter()
        c, n = self.cycle, begun.fruit
        carry = self.planner(others, n)
        drop = self.drop_rad(begun.retreat.goal_rad, n, others)
        to_drop = carry.plan(begun.retreat.goal_rad, JointTarget(drop), begun.seed + 1)
        detach, dev = begun.detach, begun.max_tcp_deviation_m
        inn = CycleMotion(n, "transfer", begun.transfer, begun.in_stretch)
        if begun.approach is not None:  # not flowing (or the transfer escaped from the margin)
            inn = (inn, CycleMotion(n, "approach", begun.approach))
        else:
            inn = (replace(inn, kind="transfer+approach"),)
        twist = () if detach is None else (CycleAction(n, "detach", _stopping_s(detach), detach),)
        if begun.out_stretch is not None and not _escaped(to_drop):
            polygon, _ = join(begun.retreat.waypoints_rad, to_drop.waypoints_rad)
            corners = self.stretch_corners(begun.out_stretch)
            kind = "retreat+to-drop" if detach is not None else "detach+retreat+to-drop"
            out = (CycleMotion(n, kind, carry.flow(polygon, corners), begun.out_stretch),)
            dev = max(dev, corners.max_deviation_m)
        else:
            out = (CycleMotion(n, "retreat", begun.retreat, begun.out_stretch), CycleMotion(n, "to-drop", to_drop))
        steps = (*inn, CycleAction(n, "close", c.close_time_s), *twist, *out, CycleAction(n, "open", c.open_time_s))
        planning_s = begun.planning_time_s + time.perf_counter() - t0
        rests = [begun.start_rad, begun.approach.goal_rad if begun.approach else begun.transfer.goal_rad]
        rests += [] if detach is None or c.detach != "twist" else [detach.goal_rad]
        rests.append(drop)
        return FruitCycle(n, begun.start_rad, steps, planning_s, dev, self._lower_bound_s(rests))

    def _lower_bound_s(self, rests: list[np.ndarray]) -> float:
        """The fruit's cycle can be no faster (FruitCycle.lower_bound_s): eq. 13 between the poses
        where the arm is still, each junction's settle (the grasp, a twist's end, the drop), the
        gripper's times."""
        lb = self.planner((), None).direct_time_s
        motions = sum(float(lb(a, b[None])[0]) for a, b in zip(rests, rests[1:], strict=False))
        c = self.cycle
        return motions + (len(rests) - 1) * self.profile.settle_time_s + c.close_time_s + c.open_time_s

    # --- many fruits -------------------------------------------------------------------------
    def estimate(self, start_rad, names: tuple[str, ...]) -> tuple[list[str], list[Skipped], float]:
        """The pick order from lower bounds (eq. 13 per motion, gripper times, drop trips), the
        fruits that cannot be picked at all, and the order's estimated cycle time."""
        start = np.asarray(start_rad, dtype=float)
        lb = self.planner((), None).direct_time_s
        ok, skipped, pre, body = [], [], [], []
        drop = None
        for name in names:
            try:
                fruit = self.scene.fruit(name)
                # Feasible once the other fruits are gone: one blocked by a neighbour is picked after it.
                g = self.grasps(fruit, start, ())[0]
                if drop is None:
                    drop = self.drop_rad(g.pregrasp_rad, name, ())
            except PickdError as exc:
                skipped.append(Skipped(name, str(exc)))
                continue
            inout = float(lb(g.pregrasp_rad, g.grasp_rad[None])[0])
            c = self.cycle
            detach = math.radians(c.twist_deg) / self.profile.velocity_max_rad_s[-1] if c.detach == "twist" else 0.0
            ok.append(name)
            pre.append(g.pregrasp_rad)  # where the fruit's steps start and end (the retreat comes back)
            body.append(2 * inout + c.close_time_s + c.open_time_s + detach)
        if not ok:
            return [], skipped, 0.0
        pre_a, body_a = np.stack(pre), np.array(body)
        to_drop = np.array([float(lb(q, drop[None])[0]) for q in pre])
        first = lb(start, pre_a) + body_a + to_drop
        after = np.array([lb(drop, pre_a) + body_a + to_drop for _ in ok])
        order = best_order(first, after)
        est = float(first[order[0]] + sum(after[a, b] for a, b in zip(order, order[1:], strict=False)))
        return [ok[i] for i in order], skipped, est

    def plan_cycle(self, start_rad, names: tuple[str, ...] | None = None, seed: int = 0) -> CyclePlan:
        """Order the fruits, then plan each from where the last one ended; every fruit of the
        scene not yet picked is an obstacle, whether `names` asks for it or not."""
        t0 = time.perf_counter()
        names = tuple(f.name for f in self.scene.fruits) if names is None else tuple(names)
        for n in names:
            self.scene.fruit(n)  # an unknown name is an InputError naming the fruits there are
        order, skipped, estimate = self.estimate(start_rad, names)
        left = [f.name for f in self.scene.fruits]  # on the plant, asked for or not: obstacles
        here = np.asarray(start_rad, dtype=float)
        fruits = []
        queue, deferred = list(order), set()
        k = 0
        while queue:
            name = queue.pop(0)
            try:
                fc = self.plan_fruit(here, name, tuple(n for n in left if n != name), seed + 10 * k)
            except PickdError as exc:
                if name not in deferred and len(queue) > 0:  # perhaps blocked by a fruit still to be picked
                    deferred.add(name)
                    queue.append(name)
                else:
                    skipped.append(Skipped(name, str(exc)))
                continue
            k += 1
            fruits.append(fc)
            left.remove(name)
            here = fc.end_rad
        return CyclePlan(tuple(fruits), tuple(skipped), time.perf_counter() - t0, estimate)
