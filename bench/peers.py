"""pickd against the field: OMPL planners, TOPP-RA and Ruckig timing, and the physical limit.

    python -m bench.peers [--scenes 20] [--seeds 3] [--ao-budget 0.5] [--write-docs]

Planning: on the default scene (home -> each fruit, fruit -> next fruit, several seeds) and on
generated greenhouse scenes (`daemon.core.scenegen`), every planner gets the same start and goal
configurations, the same joint space and bounds, and the same collision checker: our state
validity and our certified straight-line validator (`daemon.core.line_validator`) for every edge, so no planner
checks edges more coarsely than another. OMPL's planners are followed by OMPL's own path
simplification; RRTConnect stops at its first solution, PRM and BIT* (asymptotically optimal) run
for a fixed budget. Every path is then timed by the paper's method (rest at every corner,
0.2 s settle per intermediate stop, the last line at the drive's arrival), so path quality is
compared in seconds of robot motion. The physical limit of a query is its direct line ignoring
obstacles: max_i t_i,f (eq. 13), each joint alone ending at the drive's arrival (the robot
profile's, docs/motion-core.md "The final settle") as every timed motion here does.

Timing: on our final paths, our timing against TOPP-RA (rest at every corner, so each line is a
rest-to-rest problem) and, per line, against Ruckig with phase synchronisation (a straight line in
joint space) and unbounded jerk.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from importlib.metadata import version
from itertools import pairwise
from pathlib import Path

import numpy as np

from daemon.core.pick import JointTarget, PickPlanner
from daemon.core.plan import AcaSettings, AriadnesClew, remove_waypoints
from daemon.core.scene import default_scene
from daemon.core.scenegen import aisle_scene, greenhouse_scene
from daemon.core.timing import direct_lower_bound_s, time_path, time_segment
from mk2spec.errors import NoPathError
from mk2spec.robot import default_profile

PLANNERS = ("pickd", "pickd (first answer)", "pickd (ACA + removal only)", "OMPL RRTConnect", "OMPL PRM", "OMPL BIT*")


# --- OMPL on our checker -----------------------------------------------------------------------
class OmplProblem:
    def __init__(self, planner: PickPlanner):
        from ompl import base as ob

        self.ob = ob
        p = planner.profile
        self.dof = p.dof
        self.space = ob.RealVectorStateSpace(p.dof)
        bounds = ob.RealVectorBounds(p.dof)
        for i in range(p.dof):
            bounds.setLow(i, float(p.position_min_rad[i]))
            bounds.setHigh(i, float(p.position_max_rad[i]))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        world, validator = planner.world, planner.validator
        self.si.setStateValidityChecker(lambda s: world.is_valid(self.vec(s)))

        class CertifiedLines(ob.MotionValidator):  # our edge check, for every planner
            def checkMotion(inner, a, b, *rest):  # noqa: N805
                return validator.check(self.vec(a), self.vec(b)).free

        self._mv = CertifiedLines(self.si)
        self.si.setMotionValidator(self._mv)
        self.si.setup()

    def vec(self, s) -> np.ndarray:
        return np.array([s[i] for i in range(self.dof)])

    def state(self, q):
        s = self.space.allocState()
        for i, v in enumerate(q):
            s[i] = float(v)
        return s

    def solve(self, name: str, start, goal, budget_s: float, seed: int):
        from ompl import geometric as og
        from ompl import util as ou

        ou.RNG.setSeed(seed + 1)
        ss = og.SimpleSetup(self.si)
        ss.setStartAndGoalStates(self.state(start), self.state(goal))
        planner = {"OMPL RRTConnect": og.RRTConnect, "OMPL PRM": og.PRM, "OMPL BIT*": og.BITstar}[name](self.si)
        if name != "OMPL RRTConnect":
            ss.setOptimizationObjective(self.ob.PathLengthOptimizationObjective(self.si))
        ss.setPlanner(planner)
        t0 = time.perf_counter()
        solved = ss.solve(budget_s)
        if not ss.haveExactSolutionPath():
            return None, time.perf_counter() - t0
        ss.simplifySolution(1.0)
        elapsed = time.perf_counter() - t0
        path = ss.getSolutionPath()
        del solved
        return np.array([self.vec(path.getState(i)) for i in range(path.getStateCount())]), elapsed


# --- queries and runs ---------------------------------------------------------------------------
def queries(planner: PickPlanner):
    from daemon.core.pick import FruitTarget

    home = planner.profile.home_rad
    goals = [planner.goal_for(home, FruitTarget(f.name)) for f in planner.scene.fruits]
    out = [(home, g) for g in goals] + list(pairwise(goals))
    return out


def lower_bound_s(profile, a, b) -> float:
    """The direct line ignoring obstacles, each joint alone (eq. 13), ending at the drive's arrival."""
    return float(
        direct_lower_bound_s(b - a, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.arrival)
    )


def motion_time_s(profile, path) -> float:
    """The path with stops, timed our way (eqs. 11-23, the last line at the drive's arrival)."""
    return time_path(
        path, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, profile.settle_time_s, profile.arrival
    ).motion_time_s


def smooth_time_s(planner: PickPlanner, path) -> float:
    """The path smoothed and timed our way (blends certified in the same checker, time-optimal
    along the path; never slower than with stops): every planner's path gets the same."""
    return planner.smooth(np.asarray(path))[0].motion_time_s


def run_planning(label, scenes, seeds, ao_budget_s, budget_s):
    profile = default_profile()
    rows = {name: [] for name in PLANNERS}
    paths = []
    for scene in scenes:
        # every query afresh, as the OMPL planners plan it (no experience from the queries before)
        planner = PickPlanner(profile, scene, reuse=False)  # with its time optimization, the default
        first = PickPlanner(profile, scene, settings=AcaSettings(optimize_rounds=0), reuse=False)
        ompl = OmplProblem(planner)
        for start, goal in queries(planner):
            bound = lower_bound_s(profile, start, goal)
            for seed in seeds:
                for name, p in (("pickd", planner), ("pickd (first answer)", first)):
                    try:
                        plan = p.plan(start, JointTarget(goal), seed=seed)  # smooth, the default
                        stops = motion_time_s(profile, plan.waypoints_rad)
                        rows[name].append(
                            (
                                True,
                                plan.planning_time_s,
                                stops,
                                len(plan.waypoints_rad) - 2,
                                bound,
                                plan.trajectory.motion_time_s,
                            )
                        )
                        if p is planner:
                            paths.append(plan.waypoints_rad)
                    except NoPathError:
                        rows[name].append((False, budget_s, None, None, bound, None))
                t0 = time.perf_counter()
                try:
                    raw = AriadnesClew(planner.space, planner.validator, planner.settings).solve(start, goal, seed)
                    path = remove_waypoints(raw.path_rad, planner.validator)
                    elapsed = time.perf_counter() - t0
                    stops, smooth = motion_time_s(profile, path), smooth_time_s(planner, path)
                    rows["pickd (ACA + removal only)"].append((True, elapsed, stops, len(path) - 2, bound, smooth))
                except NoPathError:
                    row = (False, time.perf_counter() - t0, None, None, bound, None)
                    rows["pickd (ACA + removal only)"].append(row)
                for name in PLANNERS[3:]:
                    path, elapsed = ompl.solve(
                        name, start, goal, budget_s if name == "OMPL RRTConnect" else ao_budget_s, seed
                    )
                    if path is None:
                        rows[name].append((False, elapsed, None, None, bound, None))
                    else:
                        smooth = smooth_time_s(planner, path)
                        rows[name].append((True, elapsed, motion_time_s(profile, path), len(path) - 2, bound, smooth))
    return label, rows, paths


def summarize(label, rows):
    out = []
    for name, rs in rows.items():
        ok = [r for r in rs if r[0]]
        t = np.array([r[1] for r in ok]) * 1e3
        m = np.array([r[2] for r in ok])
        ratio = np.array([r[2] / r[4] for r in ok if r[4] > 0])
        smooth_ratio = np.array([r[5] / r[4] for r in ok if r[4] > 0])
        out.append(
            {
                "set": label,
                "planner": name,
                "n": len(rs),
                "success": len(ok) / max(1, len(rs)),
                "t_med": np.median(t),
                "t_p95": np.percentile(t, 95),
                "stops": np.mean([r[3] for r in ok]),
                "m_med": np.median(m),
                "m_mean": np.mean(m),
                "ratio_med": np.median(ratio),
                "smooth_ratio_med": np.median(smooth_ratio),
                "sm_med": np.median([r[5] for r in ok]),
                "times_ms": [r[1] * 1e3 for r in rs],
            }
        )
    return out


# --- timing peers -------------------------------------------------------------------------------
def toppra_duration(profile, path, gridpoints: int = 400) -> tuple[float, float]:
    """Sum over lines of TOPP-RA's rest-to-rest time, plus the settle at intermediate stops; (s, compute s)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("WARNING")
    vlim = np.column_stack([-profile.velocity_max_rad_s, profile.velocity_max_rad_s])
    alim = np.column_stack([-profile.acceleration_max_rad_s2, profile.acceleration_max_rad_s2])
    total, t0 = 0.0, time.perf_counter()
    for a, b in pairwise(path):
        line = ta.SplineInterpolator([0.0, 1.0], np.stack([a, b]))
        inst = algo.TOPPRA(
            [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)],
            line,
            gridpoints=np.linspace(0, 1, gridpoints + 1),
            parametrizer="ParametrizeConstAccel",
        )
        total += inst.compute_trajectory(0.0, 0.0).duration
    return total + profile.settle_time_s * (len(path) - 2), time.perf_counter() - t0


def ruckig_duration(profile, a, b) -> tuple[float, float]:
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = profile.dof
    inp = InputParameter(n)
    inp.current_position, inp.target_position = a.tolist(), b.tolist()
    inp.current_velocity = inp.target_velocity = [0.0] * n
    inp.current_acceleration = inp.target_acceleration = [0.0] * n
    inp.max_velocity = profile.velocity_max_rad_s.tolist()
    inp.max_acceleration = profile.acceleration_max_rad_s2.tolist()
    inp.max_jerk = [math.inf] * n
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(n)
    t0 = time.perf_counter()
    result = Ruckig(n).calculate(inp, traj)
    elapsed = time.perf_counter() - t0
    if result not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig: {result}")
    # Phase synchronisation falls back to time synchronisation where the scaled profiles would
    # break a bound (eq. 23 failing): then the motion leaves the straight line. Tell which.
    delta = b - a
    j = int(np.argmax(np.abs(delta)))
    on_line = True
    for t in np.linspace(0.0, traj.duration, 21):
        q = np.array(traj.at_time(t)[0])
        s = (q[j] - a[j]) / delta[j]
        on_line &= bool(np.allclose(q, a + s * delta, atol=1e-6))
    return traj.duration, elapsed, on_line


def random_lines(profile, n: int, seed: int = 0):
    """Lines between random configurations: every joint moves, the roll too, so that eq. (23)
    fails on some of them (line-limited) as well as holding on others."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(profile.position_min_rad, profile.position_max_rad, (n, profile.dof))
    b = rng.uniform(profile.position_min_rad, profile.position_max_rad, (n, profile.dof))
    return list(zip(a, b, strict=True))


def run_timing(paths):
    profile = default_profile()
    v, acc = profile.velocity_max_rad_s, profile.acceleration_max_rad_s2
    topp, ruck = [], []
    extra = random_lines(profile, 300)
    lines = [(a, b) for path in paths for a, b in pairwise(path)] + extra
    for path in list(paths) + [np.stack(line) for line in extra[:60]]:  # some lines are line-limited
        if len(path) < 2:
            continue
        t0 = time.perf_counter()
        ours = time_path(path, v, acc, profile.settle_time_s).motion_time_s
        ours_s = time.perf_counter() - t0
        theirs, theirs_s = toppra_duration(profile, path)
        topp.append((ours, theirs, ours_s, theirs_s))
    for a, b in lines:
        t0 = time.perf_counter()
        seg = time_segment(a, b, v, acc)
        seg_s = time.perf_counter() - t0
        r, r_s, on_line = ruckig_duration(profile, a, b)
        ruck.append((seg.duration_s, r, seg_s, r_s, seg.profile, on_line, seg.lower_bound_s))
    return topp, ruck


# --- report -------------------------------------------------------------------------------------
def plot_times(summaries, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(PLANNERS)
    data = [np.concatenate([np.array(s["times_ms"]) for s in summaries if s["planner"] == n]) for n in names]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=12, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("planning time per query (ms, log)")
    ax.set_title("Planning time per planner, same checker, all queries")
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def report(summaries, topp, ruck, args, wall_s) -> str:
    lines = [
        "| scene set | planner | queries | success | planning median / p95 (ms) | via points (mean) | "
        "motion with stops median / mean (s) | smooth motion median (s) | motion / physical limit, stops "
        "vs smooth (median) |",
        "|" + "---|" * 9,
    ]
    for s in summaries:
        lines.append(
            f"| {s['set']} | {s['planner']} | {s['n']} | {100 * s['success']:.0f}% | {s['t_med']:.1f} / "
            f"{s['t_p95']:.1f} | {s['stops']:.2f} | {s['m_med']:.2f} / {s['m_mean']:.2f} | {s['sm_med']:.2f} | "
            f"{s['ratio_med']:.2f} vs {s['smooth_ratio_med']:.2f} |"
        )
    t = np.array(topp)
    rel = np.abs(t[:, 0] - t[:, 1]) / t[:, 1]
    straight = [x for x in ruck if x[5]]
    left = [x for x in ruck if not x[5]]
    r = np.array([x[:4] for x in straight], dtype=float)
    rrel = np.abs(r[:, 0] - r[:, 1]) / r[:, 1]
    limited = sum(1 for x in straight if x[4] == "line-limited")
    # Where Ruckig left the line, its time is the no-line optimum max_i t_i,f: our lower bound.
    lb = np.array([[x[6], x[1], x[0]] for x in left], dtype=float).reshape(-1, 3)
    lb_rel = np.abs(lb[:, 0] - lb[:, 1]) / lb[:, 1] if len(lb) else np.zeros(1)
    cost = (lb[:, 2] - lb[:, 1]) / lb[:, 1] if len(lb) else np.zeros(1)
    lines += [
        "",
        "| timing | paths / lines | max relative difference | median | ours: median compute | peer: median compute |",
        "|---|---|---|---|---|---|",
        f"| ours vs TOPP-RA (our paths, rest at corners, + 60 random lines) | {len(t)} paths | "
        f"{100 * rel.max():.2e}% | "
        f"{100 * np.median(rel):.2e}% | {1e3 * np.median(t[:, 2]):.3f} ms | {1e3 * np.median(t[:, 3]):.1f} ms |",
        f"| ours vs Ruckig, where Ruckig's phase sync stays on the line (lines of those paths + 300 random "
        f"lines, unbounded jerk) | {len(r)} lines ({limited} line-limited) | {100 * rrel.max():.2e}% | "
        f"{100 * np.median(rrel):.2e}% | {1e6 * np.median(r[:, 2]):.0f} us | {1e6 * np.median(r[:, 3]):.0f} us |",
        f"| our no-line bound max_i t_i,f vs Ruckig, where Ruckig fell back to time sync (off the line) | "
        f"{len(lb)} lines | {100 * lb_rel.max():.2e}% | {100 * np.median(lb_rel):.2e}% | | |",
        "",
        f"Where Ruckig leaves the line (eq. 23 fails for the scaled bounds; the MK2's roll, whose v/a differs "
        f"most, is the usual cause), staying on the line costs our motion {100 * np.median(cost):.1f}% "
        f"(median, max {100 * np.max(cost):.1f}%) over Ruckig's time-synchronised motion; but only the straight "
        f"line is the one the planner proved collision-free.",
        "",
        "The paper, for reference: planning 15 s, timing 0.03 s, motion 3.68 s computed (3.62 s measured), "
        "on a 2004 PC.",
        "",
        f"(bench wall time {wall_s:.0f} s)",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per query on the default scene")
    ap.add_argument("--aisles", type=int, default=10, help="harder scenes (direct lines blocked)")
    ap.add_argument("--ao-budget", type=float, default=0.5, help="time budget of PRM and BIT*, s")
    ap.add_argument("--budget", type=float, default=2.0, help="budget of pickd and RRTConnect, s")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE if hasattr(ou, "LogLevel") else ou.LOG_NONE)
    from bench.docs import DOC, pin_to_one_core, publish

    pin_to_one_core()
    t0 = time.perf_counter()
    sets = [
        run_planning("default scene", [default_scene()], range(args.seeds), args.ao_budget, args.budget),
        run_planning(
            f"{args.scenes} generated scenes",
            [greenhouse_scene(s) for s in range(args.scenes)],
            [0],
            args.ao_budget,
            args.budget,
        ),
        run_planning(
            f"{args.aisles} aisle scenes",
            [aisle_scene(s) for s in range(args.aisles)],
            [0],
            args.ao_budget,
            args.budget,
        ),
    ]
    summaries = [s for label, rows, _ in sets for s in summarize(label, rows)]
    paths = [p for _, _, ps in sets for p in ps]
    topp, ruck = run_timing(paths)
    if args.write_docs:
        plot_times(summaries, DOC.parent / "img" / "planning-times.png")
    publish(
        "peers",
        f"python -m bench.peers --scenes {args.scenes} --seeds {args.seeds} --aisles {args.aisles} "
        f"--ao-budget {args.ao_budget:g} "
        "--write-docs",
        report(summaries, topp, ruck, args, time.perf_counter() - t0),
        args.write_docs,
        machine_note=f"ompl {version('ompl')}, toppra {version('toppra')}, ruckig {version('ruckig')}",
        footer="\n![planning time per planner](img/planning-times.png)\n",
    )
    # nanobind reports OMPL's interpreter-exit reference leaks on stderr: leave without them.
    os._exit(0)


if __name__ == "__main__":
    main()
