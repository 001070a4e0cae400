"""pickctl's verbs that work without a daemon (plan, log, robot, scene): they load the planner, the
records' reader or the robot model, so they are imported only when one of them runs."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from daemon.cli.args import floats as _floats
from daemon.core.pick import (
    CartesianTarget,
    FruitTarget,
    JointTarget,
    PickPlan,
    PickPlanner,
)
from daemon.core.plan import AcaSettings
from daemon.core.scene import Scene, default_scene, load_scene
from daemon.core.wire import plan_to_dict
from mk2spec.errors import InputError
from mk2spec.motion import MotionKind
from mk2spec.robot import default_profile, load_profile


def _target(args, dof: int):
    approach = tuple(_floats(args.approach, 3, "--approach")) if args.approach else None
    roll = math.radians(args.roll)
    if args.to is not None:
        return JointTarget(np.radians(_floats(args.to, dof, "--to")))
    if args.to_fruit is not None:
        return FruitTarget(args.to_fruit, approach, roll)
    return CartesianTarget(tuple(_floats(args.to_xyz, 3, "--to-xyz")), approach, roll, "--to-xyz")


def _print_plan(plan: PickPlan, label: str, out) -> None:
    traj = plan.trajectory

    def fmt(q) -> str:
        return "[" + ", ".join(f"{v:8.2f}" for v in np.degrees(q)) + "]"

    print(f"scene {plan.scene_name}: {label}", file=out)
    print("waypoints (deg):", file=out)
    for i, w in enumerate(traj.waypoints_rad):
        print(f"  {i + 1:2d} {fmt(w)}", file=out)
    if traj.kind is MotionKind.SMOOTH:  # one motion through the via points
        path = traj.segments[0].path
        radii = ", ".join(f"{r:.3f}" for r in path.radii[1:-1])
        print(
            f"smooth through {len(traj.waypoints_rad) - 2} via point(s) (blend half-lengths {radii} rad), "
            f"stopping at {len(traj.stops)}",
            file=out,
        )
        print(f"motion time {traj.motion_time_s:.3f} s, time-optimal along the path", file=out)
    else:
        print("segments:", file=out)
        for k, seg in enumerate(traj.segments):
            print(
                f"  {k + 1:2d} {seg.duration_s:7.3f} s  limiting joint {seg.limiting_joint + 1}  {seg.profile}",
                file=out,
            )
        stops = max(0, len(traj.segments) - 1)
        print(
            f"motion time {traj.motion_time_s:.3f} s ({len(traj.segments)} segment(s), {stops} intermediate "
            f"stop(s) x {traj.settle_s:.2f} s settle)",
            file=out,
        )
    print(
        f"computation: planning {plan.planning_time_s * 1000:.1f} ms, timing {plan.timing_time_s * 1000:.2f} ms",
        file=out,
    )
    o = plan.optimization
    if o is not None and o.rounds:
        print(
            f"optimization: first answer in {o.first_solution_s * 1000:.1f} ms with {o.first_motion_time_s:.3f} s "
            f"of motion; {o.rounds} more round(s): {traj.motion_time_s:.3f} s",
            file=out,
        )
    for note in plan.notes:
        print(f"note: {note}", file=out)


def _scene(args) -> Scene:
    """--scene (default: the shipped one) with the --cloud files added."""
    scene = load_scene(args.scene) if args.scene else default_scene()
    return scene.with_cloud_files(args.cloud, args.cloud_resolution) if args.cloud else scene


def cmd_plan(args) -> int:
    if args.daemon:
        return _plan_in_daemon(args)
    profile = load_profile(args.profile) if args.profile else default_profile()
    scene = _scene(args)
    if args.budget is None:
        args.budget = AcaSettings.time_budget_s
    if args.optimize_rounds is None:
        args.optimize_rounds = AcaSettings.optimize_rounds
    if not (args.budget > 0 and math.isfinite(args.budget)):
        raise InputError(f"--budget: expected a time > 0 s, got {args.budget}")
    start = np.radians(_floats(args.start, profile.dof, "--from")) if args.start else profile.home_rad
    if args.cycle:
        return _plan_cycle(args, profile, scene, start)
    if args.optimize_rounds < 0:
        raise InputError(f"--optimize-rounds: expected a count >= 0, got {args.optimize_rounds}")
    settings = AcaSettings(time_budget_s=args.budget, optimize_rounds=args.optimize_rounds)
    planner = PickPlanner(profile, scene, args.margin, settings)
    target = _target(args, profile.dof)
    plan = planner.plan(start, target, seed=args.seed, motion=args.motion)
    if args.json:
        print(json.dumps(plan_to_dict(plan, 1.0 / args.rate)))
    else:
        label = (
            args.to_fruit
            and f"fruit {args.to_fruit}"
            or args.to_xyz
            and f"TCP [{args.to_xyz}] m"
            or f"joints [{args.to}] deg"
        )
        _print_plan(plan, f"{'home' if not args.start else 'start'} -> {label}", sys.stdout)
    return 0


def _plan_cycle(args, profile, scene, start) -> int:
    from daemon.core.cycle import CyclePlanner, CycleSettings
    from daemon.core.wire import cycle_to_dict

    if args.daemon:
        raise InputError("--cycle --daemon: the daemon runs cycles with 'pickctl pick'")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise InputError(f"--rate: expected a rate > 0 Hz, got {args.rate}")
    planner = CyclePlanner(
        profile,
        scene,
        args.margin,
        AcaSettings(time_budget_s=args.budget),
        CycleSettings(detach=args.detach, flow=not args.stops),
    )
    if scene.drop is None:
        raise InputError(f"scene {scene.name!r}: --cycle needs a [drop] table (where the gripper opens over the crate)")
    cycle = planner.plan_cycle(start, seed=args.seed)
    if args.json:
        print(json.dumps(cycle_to_dict(cycle, 1.0 / args.rate)))
        return 0 if cycle.fruits else 3
    print(f"scene {scene.name}: pick cycle of {len(scene.fruits)} fruit(s), order {' -> '.join(cycle.sequence) or '-'}")
    for fc in cycle.fruits:
        parts = ", ".join(f"{s.kind} {s.duration_s:.2f}" for s in fc.steps)
        print(f"  {fc.fruit}: {fc.time_s:6.2f} s  ({parts}; planned in {fc.planning_time_s * 1000:.0f} ms)")
    for s in cycle.skipped:
        print(f"  {s.fruit}: skipped: {s.reason}")
    if cycle.fruits:
        print(
            f"cycle {cycle.cycle_time_s:.2f} s, {cycle.seconds_per_fruit:.2f} s per fruit, "
            f"{3600.0 / cycle.seconds_per_fruit:.0f} fruits per hour; planning {cycle.planning_time_s * 1000:.0f} ms"
        )
        print(
            f"lower bound {cycle.lower_bound_s:.2f} s (the arm's limit for these fruits, obstacles ignored): "
            f"the cycle takes {cycle.cycle_time_s / cycle.lower_bound_s:.2f}x that"
        )
        return 0
    print("no fruit can be picked")
    return 3


def _plan_in_daemon(args) -> int:
    from daemon.cli.client import Client
    from daemon.cli.daemon_verbs import socket_path, target_fields

    if args.cloud:
        raise InputError("--cloud --daemon: pickd plans in its own scene (the clouds go to it with the scene)")
    fields = target_fields(args)
    if args.start:
        fields["from_deg"] = _floats(args.start, None, "--from")
    with Client(socket_path(args)) as c:
        result = c.call("plan", **fields)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"plan {result['plan_id']}: {len(result['segments'])} segment(s), motion {result['motion_time_s']:.3f} s, "
            f"planned in {result['planning_time_s'] * 1000:.1f} ms; run it with 'pickctl execute {result['plan_id']}'"
        )
    return 0


def cmd_log(args) -> int:
    from daemon.cli import logtools

    path = Path(args.file)
    if not path.is_file():
        raise InputError(f"log {args.log_command}: {path}: no such file")
    if args.log_command == "summary":
        s = logtools.summarize(path)
        print(json.dumps(s) if args.json else logtools.format_summary(s))
        return 0
    try:
        out = logtools.plot(path, args.output)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(f"wrote {out}")
    return 0


def cmd_robot(args) -> int:
    from mk2spec.robot.urdf import urdf

    text = urdf(load_profile(args.profile) if args.profile else default_profile())
    if args.output:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        sys.stdout.write(text)
    return 0


def _saved_plan(path: str, profile) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Start, goal and TCP path of a plan saved as `pickctl plan --json` prints it."""
    from mk2spec.robot.kinematics import Kinematics

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"--plan {path}: cannot read a plan's JSON: {exc}") from None
    samples = (data.get("trajectory") or {}).get("positions_deg") if isinstance(data, dict) else None
    samples = samples or (data.get("waypoints_deg") if isinstance(data, dict) else None)
    q = np.radians(np.asarray(samples, dtype=float)) if samples else np.zeros((0, profile.dof))
    if q.ndim != 2 or q.shape[0] < 2 or q.shape[1] != profile.dof:
        raise InputError(
            f"--plan {path}: expected trajectory.positions_deg or waypoints_deg with {profile.dof} angles per row"
        )
    return q[0], q[-1], [Kinematics(profile).tcp(q)[0]]


def cmd_scene(args) -> int:
    from daemon.cli import scene_picture

    profile = load_profile(args.profile) if args.profile else default_profile()
    scene = _scene(args)
    start = np.radians(_floats(args.start, profile.dof, "--from")) if args.start else profile.home_rad
    violations = profile.limit_violations(start, "--from")
    if violations:
        raise InputError("; ".join(violations))
    goal, paths, title = None, [], f"scene {scene.name}"
    if args.plan:
        start, goal, paths = _saved_plan(args.plan, profile)
        title += f": plan {Path(args.plan).name}"
    elif args.cycle:
        from daemon.core.cycle import CyclePlanner

        if scene.drop is None:
            raise InputError(f"scene {scene.name!r}: --cycle needs a [drop] table")
        cycle = CyclePlanner(profile, scene).plan_cycle(start, seed=args.seed)
        plans = [s.plan for fc in cycle.fruits for s in fc.steps if getattr(s, "plan", None) is not None]
        paths = [scene_picture.tcp_path(profile, p.trajectory) for p in plans]
        title += f": pick cycle {' -> '.join(cycle.sequence) or '-'}"
    elif args.to or args.to_fruit or args.to_xyz:
        plan = PickPlanner(profile, scene).plan(start, _target(args, profile.dof), seed=args.seed, motion=args.motion)
        goal, paths = plan.goal_rad, [scene_picture.tcp_path(profile, plan.trajectory)]
        title += f": {args.to_fruit or args.to_xyz or args.to} in {plan.trajectory.motion_time_s:.2f} s ({args.motion})"
    out = scene_picture.draw(scene, profile, args.output, start, goal, paths, title)
    print(f"wrote {out}")
    return 0
