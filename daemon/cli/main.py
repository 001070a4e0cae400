"""pickctl: the command-line interface of pickd.

    pickctl plan [--scene FILE] [--cloud FILE ...] [--from DEG,...]
                 (--to DEG,... | --to-fruit NAME | --to-xyz X,Y,Z | --cycle) [--approach X,Y,Z] [--roll DEG]
                 [--seed N] [--budget S] [--margin M] [--optimize-rounds N] [--json] [--daemon]
    pickctl execute [PLAN_ID | --to ... | --to-fruit NAME | --to-xyz X,Y,Z] [--no-wait] [--json]
    pickctl pick (--all | NAME ...) [--json]
    pickctl status | stop | reset | home [--json]
    pickctl demo
    pickctl log summary FILE | pickctl log plot FILE -o out.png
    pickctl robot urdf [--profile FILE] [-o FILE]
    pickctl scene show [--scene FILE] [--cloud FILE ...] [--from DEG,...]
                       [--to ... | --to-fruit NAME | --to-xyz X,Y,Z | --cycle | --plan FILE] -o scene.png
    pickctl scene set FILE [--cloud FILE ...]                       (to pickd)
    pickctl scene update [--put FILE] [--cloud FILE ...] [--remove NAME ...]

`plan` works standalone (no daemon) unless --daemon; the others talk to pickd over its control
socket (--socket, else $PICKD_SOCKET, else the default path).

Exit codes: 0 ok; 1 daemon unreachable; 2 bad input (reason on stderr); 3 no path found;
4 refused by the daemon (busy, fault, stale plan); 5 the motion ended in a fault or was stopped.
"""

from __future__ import annotations

import argparse
import re
import sys

from mk2spec.errors import PickdError

# Nothing heavy here: a verb that talks to pickd (status, execute, pick) loads the client alone;
# the planner, numpy and the records' reader load with the verbs that use them (local_verbs).


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pickctl", description="Plan and run fruit picks with the MK2.")
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", help="plan a collision-free near minimum-time motion (no daemon needed)")
    plan.add_argument("--scene", help="scene file (TOML or JSON); default: the shipped greenhouse scene")
    plan.add_argument("--profile", help="robot profile (TOML); default: the shipped MK2 profile")
    _cloud_args(plan)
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
        "--stops",
        action="store_true",
        help="--cycle: every motion of its own, stopping at its end (the paper's way), not flowing "
        "through to the grasp and the drop",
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
        "--budget", type=float, default=None, metavar="S", help="planning time budget, s CPU (default: the planner's)"
    )
    plan.add_argument("--margin", type=float, default=0.01, metavar="M", help="safety margin to obstacles, m")
    plan.add_argument(
        "--optimize-rounds",
        type=int,
        default=None,
        metavar="N",
        help="after the first answer, up to N more (other seeds) while they pay; the fastest motion wins "
        "(0: none; default: the planner's)",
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
    ex.add_argument(
        "--replace", action="store_true", help="a new goal for the motion under way, handed over without stopping"
    )
    ex.add_argument("--json", action="store_true", help="print the motion result as JSON")
    _socket_option(ex)
    for name, text in (
        ("status", "the daemon's state, position and last result"),
        ("stop", "stop the arm along its path"),
        ("pause", "stop the motion on its path, to be resumed"),
        ("resume", "go on with the paused motion from where the arm stands"),
        ("reset", "clear a fault (only at rest)"),
        ("home", "move to the home pose"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--json", action="store_true")
        _socket_option(p)

    speed = sub.add_parser("speed", help="the speed override for every plan to come (0.05-1.0)")
    speed.add_argument("override", type=float, metavar="F")
    speed.add_argument("--json", action="store_true")
    _socket_option(speed)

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
    _cloud_args(show)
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
    send = scenesub.add_parser("set", help="send a scene to pickd (its clouds' files read here, sent as base64)")
    send.add_argument("file", help="scene file (TOML or JSON)")
    update = scenesub.add_parser(
        "update", help="put items into pickd's scene (added, or in place of the same name) and remove others"
    )
    update.add_argument("--put", metavar="FILE", help="a scene file whose items are put (by name)")
    update.add_argument("--remove", action="append", default=[], metavar="NAME", help="an item to remove; repeatable")
    for p in (send, update):
        _cloud_args(p)
        p.add_argument("--json", action="store_true")
        _socket_option(p)
    return parser


def _cloud_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cloud",
        action="append",
        default=[],
        metavar="FILE",
        help="a point cloud (.npy N x 3, .ply or .pcd; metres, base frame) added to the scene as an obstacle; "
        "repeatable",
    )
    p.add_argument(
        "--cloud-resolution",
        type=float,
        default=0.015,
        metavar="M",
        help="--cloud: the voxel size in m (0.005..0.05)",
    )


def _socket_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--socket",
        default=None,
        help="pickd's control socket (default: $PICKD_SOCKET, $XDG_RUNTIME_DIR/pickd.sock or /tmp/pickd-UID.sock)",
    )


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


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    from daemon.cli import daemon_verbs as cli_daemon
    from daemon.cli.client import DaemonError, DaemonUnreachable

    if args.command in ("plan", "log", "robot", "scene"):
        from daemon.cli import local_verbs as local

    try:
        if args.command == "plan":
            return local.cmd_plan(args)
        if args.command == "execute":
            return cli_daemon.cmd_execute(args)
        if args.command in ("status", "stop", "reset", "home", "pause", "resume", "speed"):
            return cli_daemon.cmd_simple(args)
        if args.command == "pick":
            return cli_daemon.cmd_pick(args)
        if args.command == "demo":
            return cli_daemon.cmd_demo(args)
        if args.command == "log":
            return local.cmd_log(args)
        if args.command == "robot":
            return local.cmd_robot(args)
        if args.command == "scene" and args.scene_command in ("set", "update"):
            from daemon.cli.scene_verbs import cmd_scene_send

            return cmd_scene_send(args)
        if args.command == "scene":
            return local.cmd_scene(args)
    except (PickdError, DaemonError, DaemonUnreachable) as exc:
        print(f"pickctl {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 2


if __name__ == "__main__":
    sys.exit(main())
