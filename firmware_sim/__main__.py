"""python -m firmware_sim (--pty | --tcp PORT) [--baud N] [fault injection]: a simulated MK2 on a
real serial-like link. Prints "PTY /dev/pts/N" or "TCP socket://127.0.0.1:PORT" on its first line."""

from __future__ import annotations

import argparse
import sys

from daemon.core.robot import default_profile, load_profile
from firmware_sim.controller import LinkFaults, Mk2Controller
from firmware_sim.realtime import take_realtime
from firmware_sim.serve import serve_pty, serve_tcp
from mk2spec.model import SimParams


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_sim", description=__doc__.splitlines()[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="open a pseudo-terminal and print its device path")
    where.add_argument("--tcp", type=int, metavar="PORT", help="listen on 127.0.0.1:PORT (0: any free port)")
    ap.add_argument(
        "--baud",
        type=int,
        default=None,
        help="line speed to emulate (default: what the host sets on the pty, else 9600; TCP: 115200)",
    )
    ap.add_argument("--profile", help="robot profile TOML (default: the shipped MK2)")
    ap.add_argument("--watchdog", type=float, default=SimParams.watchdog_s, help="setpoint watchdog, s")
    ap.add_argument("--corrupt", type=float, default=0.0, help="fraction of output frames with a flipped byte")
    ap.add_argument(
        "--corrupt-input",
        type=float,
        default=0.0,
        help="fraction of the host's lines with a flipped byte (refused by their checksum)",
    )
    ap.add_argument("--drop", type=float, default=0.0, help="fraction of output frames not sent")
    ap.add_argument("--delay", type=float, default=0.0, help="extra reply delay, s")
    ap.add_argument("--silent-after", type=float, default=None, help="stop answering S s after streaming starts")
    ap.add_argument("--exit-after", type=float, default=None, help="exit S s after streaming starts (mid-move)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gripper-miss", type=float, default=0.0, help="fraction of grasps that close on nothing (seeded)")
    ap.add_argument("--gripper-close", type=float, default=SimParams.gripper_close_s, help="gripper closing time, s")
    ap.add_argument("--gripper-open", type=float, default=SimParams.gripper_open_s, help="gripper opening time, s")
    ap.add_argument(
        "--realtime-priority",
        type=int,
        default=60,
        help="SCHED_FIFO priority when permitted (the real controller has a CPU of its own); 0: normal",
    )
    args = ap.parse_args(argv)
    take_realtime(args.realtime_priority)
    profile = load_profile(args.profile) if args.profile else default_profile()
    faults = LinkFaults(args.corrupt, args.corrupt_input, args.drop, args.delay, args.silent_after, args.seed)
    params = SimParams(
        watchdog_s=args.watchdog,
        seed=args.seed,
        gripper_close_s=args.gripper_close,
        gripper_open_s=args.gripper_open,
        gripper_miss_rate=args.gripper_miss,
    )
    try:
        controller = Mk2Controller(profile, params, faults)
    except ValueError as exc:
        print(f"firmware_sim: error: {exc}", file=sys.stderr)
        return 2
    try:
        if args.pty:
            serve_pty(controller, args.baud, args.exit_after)
        else:
            serve_tcp(controller, args.tcp, args.baud or 115200, args.exit_after)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
