"""pickctl: the command-line interface of pickd.

    pickctl plan [--scene FILE] [--from DEG,...] (--to DEG,... | --to-fruit NAME | --to-xyz X,Y,Z | --cycle)
                 [--approach X,Y,Z] [--roll DEG] [--seed N] [--budget S] [--margin M] [--optimize-rounds N]
                 [--json] [--daemon]
    pickctl execute [PLAN_ID | --to ... | --to-fruit NAME | --to-xyz X,Y,Z] [--no-wait] [--json]
    pickctl pick (--all | NAME ...) [--json]
    pickctl status | stop | reset | home [--json]
    pickctl demo
    pickctl log summary FILE | pickctl log plot FILE -o out.png
    pickctl robot urdf [--profile FILE] [-o FILE]
    pickctl scene show [--scene FILE] [--from DEG,...] [--to ... | --to-fruit NAME | --to-xyz X,Y,Z | --cycle |
                        --plan FILE] -o scene.png

`plan` works standalone (no daemon) unless --daemon; the others talk to pickd over its control
socket (--socket, else $PICKD_SOCKET, else the default path).

Exit codes: 0 ok; 1 daemon unreachable; 2 bad input (reason on stderr); 3 no path found;
4 refused by the daemon (busy, fault, stale plan); 5 the motion ended in a fault or was stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

from daemon.core.pick import (
    CartesianTarget,
    FruitTarget,
    JointTarget,
    PickPlan,
    PickPlanner,
)
from daemon.core.plan import AcaSettings
from daemon.core.scene import default_scene, load_scene
from daemon.core.wire import plan_to_dict
from mk2spec.errors import InputError, PickdError
from mk2spec.motion import MotionKind
from mk2spec.robot import default_profile, load_profile


def _floats(text: str, n: int | None, option: str) -> list[float]:
    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(values) != n:
        raise InputError(f"{option}: expected {n} values, got {len(values)} ({text!r})")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{option}: values must be finite, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pickctl", description="Plan and run fruit picks with the MK2.")
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", help="plan a collision-free near minimum-time motion (no daemon needed)")
    plan.add_argument("--scene", help="scene file (TOML or JSON); default: the shipped greenhouse scene")
    plan.add_argument("--profile", help="robot profile (TOML); default: the shipped MK2 profile")
    plan.add_argument("--from", dest="start", metavar="DEG,...", help="start joint angles in deg; default: home")
    target = plan.add_mutually_exclusive_group(required=True)
    target.add_argument("--to", metavar="DEG,...", help="goal joint angles in deg")
    target.add_argument("--to-fruit", metavar="NAME", help="a fruit of the scene")
    target.add_argument("--to-xyz", metavar="X,Y,Z", help="a TCP position in m, base frame")
    target.add_argument(
        "--cycle", action="store_true", help="the pick cycle of every fruit of the scene: order, motions, gripper"
    )
    plan.add_argument(
        "--detach", choices=("pull", "twist"), default="pull", help="--cycle: how the gripper detaches a fruit"
    )
    plan.add_argument(
        "--rate",
        type=float,
        default=250.0,
        metavar="HZ",
        help="--cycle --json: the trajectory samples' rate (the loop's)",
    )
    plan.add_argument(
        "--approach", metavar="X,Y,Z", help="gripper axis at the target; default: horizontal, away from the base"
    )
    plan.add_argument(
        "--roll", type=float, default=0.0, metavar="DEG", help="gripper roll (joint 5) at the target, deg"
    )
    plan.add_argument("--seed", type=int, default=0, help="planner seed (deterministic per seed)")
    plan.add_argument(
        "--motion",
        choices=("smooth", "stops"),
        default="smooth",
        help="smooth: corners blended and timed along the path (default); stops: the paper's, stopping at via points",
    )
    plan.add_argument(
        "--budget", type=float, default=AcaSettings.time_budget_s, metavar="S", help="planning time budget, s"
    )
    plan.add_argument("--margin", type=float, default=0.01, metavar="M", help="safety margin to obstacles, m")
    plan.add_argument(
        "--optimize-rounds",
        type=int,
        default=AcaSettings.optimize_rounds,
        metavar="N",
        help="after the first answer, up to N more (other seeds) while they pay; the fastest motion wins (0: none)",
    )
    plan.add_argument("--json", action="store_true", help="print the plan as one JSON object")
    plan.add_argument(
        "--daemon",
        action="store_true",
        help="plan in the running pickd, from the arm's current position (the plan id is kept there)",
    )
    _socket_option(plan)

    ex = sub.add_parser("execute", help="execute a plan of the running pickd, or plan and execute a target")
    ex.add_argument("plan_id", nargs="?", help="a plan id from 'pickctl plan --daemon'")
    tgt = ex.add_mutually_exclusive_group()
    tgt.add_argument("--to", metavar="DEG,...")
    tgt.add_argument("--to-fruit", metavar="NAME")
    tgt.add_argument("--to-xyz", metavar="X,Y,Z")
    ex.add_argument("--approach", metavar="X,Y,Z")
    ex.add_argument("--roll", type=float, default=0.0, metavar="DEG")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--motion", choices=("smooth", "stops"), default="smooth")
    ex.add_argument("--no-wait", action="store_true", help="return once the motion has started")
    ex.add_argument("--json", action="store_true", help="print the motion result as JSON")
    _socket_option(ex)
    for name, text in (
        ("status", "the daemon's state, position and last result"),
        ("stop", "stop the arm along its path"),
        ("reset", "clear a fault (only at rest)"),
        ("home", "move to the home pose"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--json", action="store_true")
        _socket_option(p)

    pick = sub.add_parser("pick", help="pick fruits with the running pickd: approach, grasp, detach, drop")
    which = pick.add_mutually_exclusive_group(required=True)
    which.add_argument("--all", action="store_true", help="every fruit of the daemon's scene, in the best order")
    which.add_argument("fruits", nargs="*", default=[], metavar="NAME")
    pick.add_argument("--json", action="store_true", help="print the cycle's figures as JSON")
    _socket_option(pick)

    demo = sub.add_parser("demo", help="start a simulated pickd and pick the default scene's fruits")
    demo.add_argument("--record-dir", help="where to keep the MCAP records (default: a new temporary directory)")
    demo.add_argument("--seed", type=int, default=0)

    log = sub.add_parser("log", help="read MCAP records")
    logsub = log.add_subparsers(dest="log_command", required=True)
    summary = logsub.add_parser("summary", help="channels, message counts, duration, faults")
    summary.add_argument("file")
    summary.add_argument("--json", action="store_true")
    plot = logsub.add_parser("plot", help="measured vs computed joint angles and velocities (PNG)")
    plot.add_argument("file")
    plot.add_argument("-o", "--output", required=True, help="output PNG")

    robot = sub.add_parser("robot", help="the robot model for other tools")
    robotsub = robot.add_subparsers(dest="robot_command", required=True)
    urdf = robotsub.add_parser("urdf", help="the profile as URDF (links, joints, limits, capsule geometry)")
    urdf.add_argument("--profile", help="robot profile (TOML); default: the shipped MK2 profile")
    urdf.add_argument("-o", "--output", help="output file (default: standard output)")

    scene = sub.add_parser("scene", help="look at a scene")
    scenesub = scene.add_subparsers(dest="scene_command", required=True)
    show = scenesub.add_parser(
        "show", help="a 3D picture: plants, boxes, fruits, the arm at start and goal, the TCP path"
    )
    show.add_argument("--scene", help="scene file (TOML or JSON); default: the shipped greenhouse scene")
    show.add_argument("--profile", help="robot profile (TOML); default: the shipped MK2 profile")
    show.add_argument("--from", dest="start", metavar="DEG,...", help="start joint angles in deg; default: home")
    shown = show.add_mutually_exclusive_group()
    shown.add_argument("--to", metavar="DEG,...", help="plan to these joint angles and draw the motion")
    shown.add_argument("--to-fruit", metavar="NAME", help="plan to a fruit and draw the motion")
    shown.add_argument("--to-xyz", metavar="X,Y,Z", help="plan to a TCP position and draw the motion")
    shown.add_argument("--cycle", action="store_true", help="plan the pick cycle and draw every motion of it")
    shown.add_argument(
        "--plan", metavar="FILE", help="draw a plan saved from 'pickctl plan --json' (or --daemon --json)"
    )
    show.add_argument("--approach", metavar="X,Y,Z", help="gripper axis at the target")
    show.add_argument("--roll", type=float, default=0.0, metavar="DEG", help="gripper roll at the target, deg")
    show.add_argument("--seed", type=int, default=0, help="planner seed")
    show.add_argument("--motion", choices=("smooth", "stops"), default="smooth")
    show.add_argument("-o", "--output", required=True, help="output PNG")
    return parser


def _socket_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--socket",
        default=None,
        help="pickd's control socket (default: $PICKD_SOCKET, $XDG_RUNTIME_DIR/pickd.sock or /tmp/pickd-UID.sock)",
    )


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


def cmd_plan(args) -> int:
    if args.daemon:
        return _plan_in_daemon(args)
    profile = load_profile(args.profile) if args.profile else default_profile()
    scene = load_scene(args.scene) if args.scene else default_scene()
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
        profile, scene, args.margin, AcaSettings(time_budget_s=args.budget), CycleSettings(detach=args.detach)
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
        return 0
    print("no fruit can be picked")
    return 3


# Options whose values are number lists that may start with a minus sign ("--to -20,-100,...").
_NUMBER_LIST_OPTIONS = {"--from", "--to", "--to-xyz", "--approach", "--roll"}
_NUMBER_LIST = re.compile(r"-\.?\d[\d.eE+\-]*(,[\d.eE+\-]*)*")


def _join_negative_values(argv: list[str]) -> list[str]:
    """Let "--to -20,-100" mean "--to=-20,-100" (argparse would take "-20,..." for an option)."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in _NUMBER_LIST_OPTIONS and i + 1 < len(argv) and _NUMBER_LIST.fullmatch(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _plan_in_daemon(args) -> int:
    from daemon.cli.client import Client
    from daemon.cli.daemon_verbs import socket_path, target_fields

    fields = target_fields(args, _floats)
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
    scene = load_scene(args.scene) if args.scene else default_scene()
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


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    from daemon.cli import daemon_verbs as cli_daemon
    from daemon.cli.client import DaemonError, DaemonUnreachable

    try:
        if args.command == "plan":
            return cmd_plan(args)
        if args.command == "execute":
            return cli_daemon.cmd_execute(args, _floats)
        if args.command in ("status", "stop", "reset", "home"):
            return cli_daemon.cmd_simple(args)
        if args.command == "pick":
            return cli_daemon.cmd_pick(args)
        if args.command == "demo":
            return cli_daemon.cmd_demo(args)
        if args.command == "log":
            return cmd_log(args)
        if args.command == "robot":
            return cmd_robot(args)
        if args.command == "scene":
            return cmd_scene(args)
    except (PickdError, DaemonError, DaemonUnreachable) as exc:
        print(f"pickctl {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 2


if __name__ == "__main__":
    sys.exit(main())
