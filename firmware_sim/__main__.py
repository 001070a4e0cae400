"""python -m firmware_sim (--pty | --tcp PORT | --can-slcan) [--baud N] [fault injection]: a simulated
MK2 on a real serial-like link. Prints "PTY /dev/pts/N", "TCP socket://127.0.0.1:PORT" or
"SLCAN /dev/pts/N" (the CANopen arm behind a simulated SLCAN adapter) on its first line."""

from __future__ import annotations

import argparse
import sys

from firmware_sim.controller import LinkFaults, Mk2Controller
from firmware_sim.realtime import drop_realtime, take_realtime
from firmware_sim.serve import serve_pty, serve_tcp
from mk2spec.model import SimParams
from mk2spec.robot import default_profile, load_profile


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_sim", description=__doc__.splitlines()[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="open a pseudo-terminal and print its device path")
    where.add_argument("--tcp", type=int, metavar="PORT", help="listen on 127.0.0.1:PORT (0: any free port)")
    where.add_argument(
        "--can-slcan",
        action="store_true",
        help="the arm as CANopen nodes (CiA 402 drives 1-5, gripper 6) behind an SLCAN adapter on a pty",
    )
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
    ap.add_argument(
        "--drop-input", type=float, default=0.0, help="fraction of the host's lines lost on the way in (never read)"
    )
    ap.add_argument(
        "--noisy-replies",
        action="store_true",
        help="numbered reply lines take --corrupt and --drop as the frames do (unnumbered ones never do)",
    )
    ap.add_argument(
        "--join-line",
        default=None,
        metavar="TEXT",
        help="the first host line containing TEXT loses its CR to the noise: it joins the next one (once)",
    )
    ap.add_argument(
        "--corrupt-line",
        default=None,
        metavar="TEXT",
        help="the first host line containing TEXT gets a byte flipped on the way in (refused by its checksum)",
    )
    ap.add_argument(
        "--corrupt-frame",
        type=int,
        default=None,
        metavar="N",
        help="the N-th output frame (from 1) gets a byte flipped, whatever --corrupt draws (once)",
    )
    ap.add_argument(
        "--mute-line",
        default=None,
        metavar="TEXT",
        help="the first numbered host line containing TEXT runs, but its answer never goes out (nor its replays)",
    )
    ap.add_argument("--drop", type=float, default=0.0, help="fraction of output frames not sent")
    ap.add_argument("--delay", type=float, default=0.0, help="extra reply delay, s")
    ap.add_argument("--silent-after", type=float, default=None, help="stop answering S s after streaming starts")
    ap.add_argument("--exit-after", type=float, default=None, help="exit S s after streaming starts (mid-move)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate the SLCAN bridge paces at")
    ap.add_argument(
        "--can-fault",
        action="append",
        default=[],
        metavar="KIND[:NODE]@S[+D]",
        help="CAN fault S s after the first motion (heartbeat:N, emcy:N, reboot:N, bus-off, gripper; +D its duration)",
    )
    ap.add_argument("--can-drop", type=float, default=0.0, help="fraction of PDOs and SYNCs lost on the bus")
    ap.add_argument("--heartbeat-ms", type=int, default=None, help="the nodes' heartbeat producer time at boot")
    ap.add_argument(
        "--can-csp-only",
        action="store_true",
        help="drives without interpolated position mode (0x6502 says CSP alone): pickd falls back to CSP",
    )
    ap.add_argument(
        "--trace",
        metavar="FILE",
        help="append the links' own angles each physics step (firmware_sim/trace.py; for benchmarks)",
    )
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
    # SCHED_FIFO only once the slow start (the controller's model, the CAN arm) is done: at the
    # real-time priority a start holds its CPU from every other real-time thread there for as
    # long as it computes (firmware_sim/realtime.py).
    profile = load_profile(args.profile) if args.profile else default_profile()
    faults = LinkFaults(
        args.corrupt,
        args.corrupt_input,
        args.drop,
        args.delay,
        args.silent_after,
        args.seed,
        args.join_line,
        args.corrupt_line,
        args.corrupt_frame,
        args.drop_input,
        args.noisy_replies,
        args.mute_line,
    )
    params = SimParams(
        watchdog_s=args.watchdog,
        seed=args.seed,
        gripper_close_s=args.gripper_close,
        gripper_open_s=args.gripper_open,
        gripper_miss_rate=args.gripper_miss,
    )
    if args.can_slcan:
        return _serve_can(args, profile, params)
    try:
        controller = Mk2Controller(profile, params, faults)
    except ValueError as exc:
        print(f"firmware_sim: error: {exc}", file=sys.stderr)
        return 2
    trace = _trace(args, controller.model, lambda: controller.clock_origin_s)
    take_realtime(args.realtime_priority)
    try:
        if args.pty:
            serve_pty(controller, args.baud, args.exit_after)
        else:
            serve_tcp(controller, args.tcp, args.baud or 115200, args.exit_after)
    except KeyboardInterrupt:
        pass
    finally:
        drop_realtime()
        if trace is not None:
            trace.close()
    return 0


def _trace(args, model, origin_s):
    if not args.trace:
        return None
    from firmware_sim.trace import ArmTrace

    model.trace = ArmTrace(args.trace, model.profile.dof, origin_s)
    return model.trace


def _serve_can(args, profile, params) -> int:
    import os
    import time

    import can

    from firmware_sim.canopen.drives import SimulatedCanopenArm
    from firmware_sim.canopen.faults import CanFault
    from firmware_sim.canopen.slcan import BITRATE_CODES, SlcanBridge

    try:
        faults = tuple(CanFault.parse(f) for f in args.can_fault)
        if args.bitrate not in BITRATE_CODES.values():
            raise ValueError(f"--bitrate {args.bitrate}: not an SLCAN bit rate ({sorted(BITRATE_CODES.values())})")
        if not 0.0 <= args.can_drop < 1.0:
            raise ValueError(f"--can-drop {args.can_drop}: expected a fraction in [0, 1)")
    except ValueError as exc:
        print(f"firmware_sim: error: {exc}", file=sys.stderr)
        return 2
    channel = f"firmware_sim-{os.getpid()}"
    arm = SimulatedCanopenArm(
        profile,
        can.Bus(interface="virtual", channel=channel),
        params,
        faults=faults,
        drop_fraction=args.can_drop,
        seed=args.seed,
        heartbeat_ms=args.heartbeat_ms,
        ip_supported=not args.can_csp_only,
    )
    bridge = SlcanBridge(can.Bus(interface="virtual", channel=channel), args.bitrate, bus_off=arm.is_bus_off)
    trace = _trace(args, arm.model, lambda: arm.clock_origin_s)
    take_realtime(args.realtime_priority)  # the drives' threads too, started above

    def vanish() -> bool:
        started = arm.motion_started_s
        return args.exit_after is not None and started is not None and time.monotonic() - started > args.exit_after

    try:
        bridge.serve_pty(exit_when=vanish)
    except KeyboardInterrupt:
        pass
    finally:
        drop_realtime()
        if trace is not None:
            with arm.lock:  # the physics thread appends under it
                trace.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
