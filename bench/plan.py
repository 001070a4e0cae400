"""Planning benchmark: success rate, planning time, timing time and motion time.

    python -m bench.plan [--scenes 40] [--seeds 5] [--budget 2.0] [--write-docs]

Queries: on the default scene, home -> each fruit and fruit -> next fruit, for several planner
seeds; on each generated greenhouse scene (`daemon.core.scenegen`), home -> each fruit and fruit -> next
fruit. A query that fails within the budget is retried with 10x the budget and other seeds; if
that finds a path, the query was solvable and counts as a failure, else it is reported as
"unsolved" and left out of the success rate (its solvability is unknown).
It pins itself to one core (the targets are per core); the figures are medians and p95 over
all queries of a set. One planner per scene, as pickd keeps one per world: a target's IK
solutions are computed once. Each query searches afresh (`reuse=False`), except in the "second
pass" row: a planner that has planned the scene's queries once plans them again (another seed),
answering from its experience where it connects (daemon.core.plan.experience). "First answer" is
the planner's first certified motion (IK, search, post-processing, timing, python-fcl's
re-certification); "with time optimization" adds the rounds that look for a faster motion from
other seeds (`planner.optimize_rounds`, the default).
"""

from __future__ import annotations

import argparse
import os
import time
from itertools import pairwise

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from daemon.core.pick import FruitTarget, PickPlanner  # noqa: E402
from daemon.core.plan import AcaSettings  # noqa: E402
from daemon.core.scene import default_scene  # noqa: E402
from daemon.core.scenegen import aisle_scene, greenhouse_scene  # noqa: E402
from mk2spec.errors import NoPathError  # noqa: E402
from mk2spec.robot import default_profile  # noqa: E402


def queries(scene):
    """(start fruit or None for home, goal fruit) pairs: home to each fruit, then fruit to fruit."""
    names = [f.name for f in scene.fruits]
    return [(None, n) for n in names] + list(pairwise(names))


def run_set(label, scenes, seeds, budget, profile, reuse=False):
    """Every query planned afresh (no experience), or, with `reuse`, the scene's queries once to
    gain experience and then measured a second time (the picks of a plant planned again)."""
    rows = []
    for scene in scenes:
        planner = PickPlanner(profile, scene, settings=AcaSettings(time_budget_s=budget), reuse=reuse)
        retry = PickPlanner(profile, scene, settings=AcaSettings(time_budget_s=10 * budget), reuse=False)
        if reuse:
            for start_name, goal_name in queries(scene):
                start = (
                    profile.home_rad
                    if start_name is None
                    else planner.goal_for(profile.home_rad, FruitTarget(start_name))
                )
                planner.plan(start, FruitTarget(goal_name), seed=0)
        for start_name, goal_name in queries(scene):
            start = (
                profile.home_rad if start_name is None else planner.goal_for(profile.home_rad, FruitTarget(start_name))
            )
            for seed in seeds:
                t0 = time.perf_counter()
                try:
                    plan = planner.plan(start, FruitTarget(goal_name), seed=seed)
                except NoPathError:
                    solved = False
                    for s2 in range(1000, 1003):
                        try:
                            retry.plan(start, FruitTarget(goal_name), seed=s2)
                            solved = True
                            break
                        except NoPathError:
                            pass
                    rows.append({"ok": False, "solvable": solved, "wall_s": time.perf_counter() - t0})
                    continue
                bound = float(planner.direct_time_s(plan.start_rad, plan.goal_rad[None])[0])
                with_stops = planner._time(plan.waypoints_rad).motion_time_s  # the same path, the paper's way
                rows.append(
                    {
                        "ok": True,
                        "solvable": True,
                        "planning_s": plan.planning_time_s,
                        "first_s": plan.optimization.first_solution_s,
                        "first_motion_s": plan.optimization.first_motion_time_s,
                        "rounds": plan.optimization.rounds,
                        "timing_s": plan.timing_time_s,
                        "motion_s": plan.trajectory.motion_time_s,
                        "stops_motion_s": with_stops,
                        "bound_s": bound,
                        "stops": len(plan.waypoints_rad) - 2,
                    }
                )
    solvable = [r for r in rows if r["solvable"]]
    ok = [r for r in rows if r["ok"]]
    plan_t = np.array([r["planning_s"] for r in ok])
    first_t = np.array([r["first_s"] for r in ok])
    first_motion = np.array([r["first_motion_s"] for r in ok])
    rounds = np.array([r["rounds"] for r in ok])
    timing_t = np.array([r["timing_s"] for r in ok])
    motion_t = np.array([r["motion_s"] for r in ok])
    stops = np.array([r["stops"] for r in ok])
    stops_t = np.array([r["stops_motion_s"] for r in ok])
    bound = np.array([max(r["bound_s"], 1e-9) for r in ok])
    return {
        "smooth_ratio_med": np.median(motion_t / bound),
        "first_ratio_med": np.median(first_motion / bound),
        "first_med_ms": 1e3 * np.median(first_t),
        "first_p95_ms": 1e3 * np.percentile(first_t, 95),
        "first_max_ms": 1e3 * first_t.max(),
        "rounds_med": np.median(rounds),
        "stops_ratio_med": np.median(stops_t / bound),
        "stops_motion_med_s": np.median(stops_t),
        "set": label,
        "queries": len(rows),
        "solvable": len(solvable),
        "unsolved": len(rows) - len(solvable),
        "success": len(ok) / max(1, len(solvable)),
        "plan_med_ms": 1e3 * np.median(plan_t),
        "plan_p95_ms": 1e3 * np.percentile(plan_t, 95),
        "plan_max_ms": 1e3 * plan_t.max(),
        "timing_med_ms": 1e3 * np.median(timing_t),
        "timing_max_ms": 1e3 * timing_t.max(),
        "motion_med_s": np.median(motion_t),
        "motion_p95_s": np.percentile(motion_t, 95),
        "stops_mean": stops.mean(),
        "ratio_med": np.median(plan_t / motion_t),
    }


def line_checks(profile, scenes, per_scene: int = 60) -> str:
    """The same lines checked by the kernel (grid) and by python-fcl (its conservative-advancement
    walk, the checker before the kernel, and the grid with fcl's distances): median and p95 in us."""
    from daemon.core.line_validator import MotionValidator

    rng = np.random.default_rng(0)
    times = {"kernel (grid)": [], "fcl (walk)": [], "fcl (grid)": []}
    agree = n = 0
    for scene in scenes:
        planner = PickPlanner(profile, scene)
        checkers = {
            "kernel (grid)": planner.validator,
            "fcl (walk)": MotionValidator(planner.world, "fcl", "walk"),
            "fcl (grid)": planner.reference,
        }
        lines = 0
        while lines < per_scene:
            a = rng.uniform(profile.position_min_rad, profile.position_max_rad)
            b = np.clip(a + rng.uniform(-0.8, 0.8, profile.dof), profile.position_min_rad, profile.position_max_rad)
            if not planner.world.is_valid(a):
                continue
            lines += 1
            verdict = []
            for name, checker in checkers.items():
                t0 = time.perf_counter()
                verdict.append(checker.check(a, b).free)
                times[name].append(time.perf_counter() - t0)
            n += 1
            agree += verdict[0] == verdict[2]
    rows = ["| line check | lines | median (us) | p95 (us) |", "|---|---|---|---|"]
    for name, t in times.items():
        us = np.array(t) * 1e6
        rows.append(f"| {name} | {len(us)} | {np.median(us):.0f} | {np.percentile(us, 95):.0f} |")
    return "\n".join(rows) + f"\n\nKernel and fcl (grid) agree on {agree} of {n} lines (free or blocked)."


def table(results) -> str:
    head = (
        "| set | queries | success (of solvable) | unsolved | first answer: planning median / p95 / max (ms) | "
        "with time optimization: planning median / p95 / max (ms), rounds (median) | "
        "timing median / max (ms) | motion median / p95 (s) | via points (mean) | planning / motion (median) "
        "| motion / lower bound (median): smooth, first answer -> optimized; the optimized path with stops |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in results:
        lines.append(
            f"| {r['set']} | {r['queries']} | {100 * r['success']:.1f}% | {r['unsolved']} | "
            f"{r['first_med_ms']:.1f} / {r['first_p95_ms']:.1f} / {r['first_max_ms']:.0f} | "
            f"{r['plan_med_ms']:.1f} / {r['plan_p95_ms']:.1f} / {r['plan_max_ms']:.0f}, {r['rounds_med']:.0f} | "
            f"{r['timing_med_ms']:.3f} / {r['timing_max_ms']:.3f} | "
            f"{r['motion_med_s']:.2f} / {r['motion_p95_s']:.2f} | "
            f"{r['stops_mean']:.2f} | {100 * r['ratio_med']:.2f}% | "
            f"{r['first_ratio_med']:.2f} -> {r['smooth_ratio_med']:.2f}; {r['stops_ratio_med']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40, help="generated greenhouse scenes")
    ap.add_argument("--seeds", type=int, default=5, help="planner seeds per query on the default scene")
    ap.add_argument("--aisles", type=int, default=30, help="harder generated scenes (daemon.core.scenegen.aisle_scene)")
    ap.add_argument("--budget", type=float, default=AcaSettings.time_budget_s, help="planning budget per query, s")
    ap.add_argument("--write-docs", action="store_true", help="update docs/benchmarks.md")
    args = ap.parse_args()
    from bench.docs import pin_to_one_core, publish

    pin_to_one_core()
    profile = default_profile()
    t0 = time.perf_counter()
    results = [
        run_set("default scene", [default_scene()], range(args.seeds), args.budget, profile),
        run_set(
            f"{args.scenes} generated scenes",
            [greenhouse_scene(s) for s in range(args.scenes)],
            [0],
            args.budget,
            profile,
        ),
        run_set(
            f"{args.aisles} aisle scenes (direct lines blocked)",
            [aisle_scene(s) for s in range(args.aisles)],
            [0],
            args.budget,
            profile,
        ),
        run_set(
            f"{args.aisles} aisle scenes, second pass (reuse)",
            [aisle_scene(s) for s in range(args.aisles)],
            [1],
            args.budget,
            profile,
            reuse=True,
        ),
    ]
    publish(
        "plan",
        f"python -m bench.plan --scenes {args.scenes} --seeds {args.seeds} --aisles {args.aisles} --write-docs",
        table(results) + "\n\n" + line_checks(profile, [default_scene()] + [greenhouse_scene(s) for s in range(10)]),
        args.write_docs,
    )
    print(f"(bench wall time {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
