"""pickctl commands that talk to a running pickd: execute, status, stop, reset, home, demo."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from daemon.cli.args import floats
from daemon.cli.client import Client, DaemonError, DaemonUnreachable
from daemon.service.paths import default_socket_path

EXIT_MOTION_FAILED = 5


def socket_path(args) -> Path:
    return Path(args.socket) if getattr(args, "socket", None) else default_socket_path()


def target_fields(args) -> dict:
    fields: dict = {"seed": args.seed, "motion": getattr(args, "motion", "smooth")}
    if args.to is not None:
        fields["to_deg"] = floats(args.to, None, "--to")
    elif args.to_fruit is not None:
        fields["to_fruit"] = args.to_fruit
    elif args.to_xyz is not None:
        fields["to_xyz"] = floats(args.to_xyz, 3, "--to-xyz")
    if getattr(args, "approach", None):
        fields["approach"] = floats(args.approach, 3, "--approach")
    if getattr(args, "roll", 0.0):
        fields["roll_deg"] = args.roll
    return fields


def wait_for_motion(
    client: Client, plan_id: str, out=sys.stdout, poll_s: float = 0.05, timeout_s: float = 120.0
) -> dict:
    """Show progress until the motion of plan_id has ended; its result. A daemon that goes away
    meanwhile is a DaemonUnreachable that says what was last seen of the motion."""
    shown = None
    last = None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            st = client.call("status")
        except DaemonUnreachable as exc:
            raise DaemonUnreachable(f"{exc}; motion {plan_id} last seen: {_describe(last)}") from None
        last = st
        motion = st.get("motion")
        if motion and motion["plan_id"] == plan_id:
            key = (motion["segment"], motion["phase"])
            if key != shown:
                print(
                    f"  {st['state']:8s} segment {motion['segment']}/{motion['segments']} {motion['phase']:9s} "
                    f"t = {motion['elapsed_s']:.2f} s of {motion['computed_s']:.2f} s computed",
                    file=out,
                    flush=True,
                )
                shown = key
        else:
            last = st.get("last_result")
            if last and last["plan_id"] == plan_id:
                return last
        time.sleep(poll_s)
    raise DaemonError("timeout", f"motion {plan_id} did not end within {timeout_s:.0f} s")


def _describe(st: dict | None) -> str:
    if st is None:
        return "never (no status received)"
    text = st["state"]
    motion = st.get("motion")
    if motion:
        text += (
            f", segment {motion['segment']}/{motion['segments']} {motion['phase']}, "
            f"t = {motion['elapsed_s']:.2f} s of {motion['computed_s']:.2f} s"
        )
    if st.get("position_deg") is not None:
        text += f", at {st['position_deg']} deg"
    return text


def format_result(r: dict) -> str:
    if r["measured_s"] is not None:
        diff = 100.0 * (r["measured_s"] - r["computed_s"]) / r["computed_s"]
        line = f"computed {r['computed_s']:.3f} s, measured {r['measured_s']:.3f} s ({diff:+.1f}%)"
    else:
        line = f"computed {r['computed_s']:.3f} s, {r['outcome']}"
    line += f"; final error {max(r['final_error_counts'] or [0])} count(s)"
    if r.get("fault"):
        line += f"; FAULT: {r['fault']}"
    if r.get("record"):
        line += f"; log {r['record']}"
    return line


def cmd_execute(args) -> int:
    with Client(socket_path(args)) as c:
        if args.plan_id:
            plan = c.call("execute", plan_id=args.plan_id)
        else:
            if args.to is None and args.to_fruit is None and args.to_xyz is None:
                print("pickctl execute: error: give a plan id or one of --to, --to-fruit, --to-xyz", file=sys.stderr)
                return 2
            plan = c.call("execute", **target_fields(args), **({"replace": True} if args.replace else {}))
        if not args.json:
            print(
                f"{'replacing the goal of' if plan.get('replaced') else 'executing'} {plan['plan_id']}: "
                f"{len(plan['segments'])} segment(s), computed "
                f"{plan['motion_time_s']:.3f} s, planned in {plan['planning_time_s'] * 1000:.1f} ms"
            )
        if args.no_wait:
            return 0
        result = wait_for_motion(c, plan["plan_id"], out=sys.stderr if args.json else sys.stdout)
    print(json.dumps(result) if args.json else format_result(result))
    return 0 if result["outcome"] == "done" else EXIT_MOTION_FAILED


def cmd_simple(args) -> int:
    with Client(socket_path(args)) as c:
        if args.command == "status":
            st = c.call("status")
            if args.json:
                print(json.dumps(st))
            else:
                print(f"state {st['state']}" + (f" ({st['fault']})" if st.get("fault") else ""))
                print(f"position {st.get('position_deg')} deg, in position {st.get('in_position')}")
                print(
                    f"scene {st['scene']['name']} v{st['scene']['version']}, hal {st['hal']['backend']} "
                    f"({st['hal']['lifecycle']})"
                )
                if "loop" in st:
                    lp = st["loop"]
                    print(
                        f"loop {lp['rate_hz']:.0f} Hz, {lp['ticks']} ticks, {lp['overruns']} overruns, "
                        f"lateness p99 {lp['lateness_p99_us']} us"
                    )
                if st.get("last_result"):
                    print("last motion: " + format_result(st["last_result"]))
                if st.get("gripper"):
                    print(f"gripper {st['gripper']}")
                cyc = st.get("cycle")
                if cyc:
                    at = cyc.get("current")
                    where = f", at {at['fruit']} {at['step']}" if at else ""
                    print(f"{format_cycle(cyc)}{where}; order {', '.join(cyc['order']) or '-'}")
            return 0
        if args.command == "home":
            plan = c.call("home")
            result = wait_for_motion(c, plan["plan_id"], out=sys.stderr if args.json else sys.stdout)
            print(json.dumps(result) if args.json else format_result(result))
            return 0 if result["outcome"] == "done" else EXIT_MOTION_FAILED
        result = c.call("speed", override=args.override) if args.command == "speed" else c.call(args.command)
        print(json.dumps(result) if args.json else f"{args.command}: {result}")
        return 0


def wait_for_socket(path: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DaemonUnreachable(f"pickd exited with code {proc.returncode} before it was ready")
        try:
            Client(path, timeout_s=5).close()
            return
        except DaemonUnreachable:
            time.sleep(0.05)
    raise DaemonUnreachable(f"pickd did not open {path} within {timeout_s:.0f} s")


def cmd_demo(args) -> int:
    """Start pickd on the simulated HAL, pick every fruit of the default scene (the whole cycle:
    approach, grasp, detach, drop), go home."""
    work = Path(tempfile.mkdtemp(prefix="pickd-demo-"))
    records = Path(args.record_dir) if args.record_dir else work / "records"
    sock = work / "pickd.sock"
    log_path = work / "pickd.log"
    exe = Path(sys.executable).with_name("pickd")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "daemon.service.pickd"]
    env = dict(os.environ, PICKD_SOCKET=str(sock))
    print(f"starting pickd (simulated MK2), log {log_path}")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            cmd + ["--socket", str(sock), "--record-dir", str(records), "--state-dir", str(work / "state")],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
    failed = False
    try:
        wait_for_socket(sock, proc)
        with Client(sock) as c:
            started = c.call("pick", fruits="all")
            print(f"pick cycle {started['cycle_id']}: {', '.join(started['fruits'])}")
            print(FRUIT_HEADER)
            cyc = wait_for_cycle(c, started["cycle_id"])
            print(format_cycle(cyc))
            if cyc["state"] != "done" or cyc["picked"] != len(started["fruits"]):
                failed = True
            else:
                plan = c.call("home")
                with open(os.devnull, "w") as quiet:
                    result = wait_for_motion(c, plan["plan_id"], out=quiet)
                print(f"{'home':10s} {format_result(result)}")
                failed = result["outcome"] != "done"
            lp = c.call("status").get("loop")
            if lp:
                print(
                    f"loop {lp['rate_hz']:.0f} Hz, {lp['scheduling']}, memory {lp['memory']}"
                    + (f", CPU {','.join(map(str, lp['cpus']))}" if lp.get("cpus") else "")
                    + f": {lp['ticks']} ticks, "
                    f"{lp['missed_deadlines']} missed deadlines, lateness p99 {lp['lateness_p99_us']:.0f} us "
                    f"(max {lp['lateness_max_us']:.0f}), tick work p99 {lp['work_p99_us']:.0f} us"
                )
    except (DaemonError, DaemonUnreachable) as exc:
        print(f"pickctl demo: error: {exc}", file=sys.stderr)
        failed = True
    finally:
        proc.terminate()
        try:
            rc = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
        if rc != 0:
            print(f"pickctl demo: pickd exited with code {rc} (see {log_path})", file=sys.stderr)
            failed = True
    print(f"records in {records}; 'pickctl log summary FILE' and 'pickctl log plot FILE -o out.png' read them")
    return 1 if failed else 0


def wait_for_cycle(client: Client, cycle_id: int, out=sys.stdout, poll_s: float = 0.1, timeout_s: float = 900.0):
    """Print each fruit as it ends (picked or skipped) until the cycle has ended; its progress.
    A daemon that goes away meanwhile is a DaemonUnreachable naming what was last seen."""
    shown: set[str] = set()
    last = None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            st = client.call("status")
        except DaemonUnreachable as exc:
            seen = "never" if last is None else f"{last['state']}, {last['picked']} picked, at {last['current']}"
            raise DaemonUnreachable(f"{exc}; cycle {cycle_id} last seen: {seen}") from None
        cyc = st.get("cycle")
        if cyc is None or cyc["cycle_id"] != cycle_id:
            raise DaemonError("lost_cycle", f"cycle {cycle_id} is no longer reported by pickd")
        last = cyc
        for f in cyc["fruits"]:
            if f["fruit"] not in shown and f["outcome"] in ("picked", "skipped", "fault"):
                shown.add(f["fruit"])
                print(format_fruit(f), file=out, flush=True)
        if cyc["state"] not in ("planning", "running"):
            return cyc
        time.sleep(poll_s)
    raise DaemonError("timeout", f"cycle {cycle_id} did not end within {timeout_s:.0f} s")


def format_fruit(f: dict) -> str:
    if f["outcome"] != "picked":
        return f"{f['fruit']:10s} {f['outcome'].upper()}: {f['reason']}"
    mc, mm = f["motions_computed_s"], f["motions_measured_s"]
    diff = 100.0 * (mm - mc) / mc if mc else 0.0
    return (
        f"{f['fruit']:10s} {f['exposed_planning_s'] * 1000:7.1f} ms {f['exposed_upload_s'] * 1000:7.1f} ms "
        f"{mc:7.3f} s {mm:7.3f} s {diff:+5.1f}% {f['gripper_s']:6.3f} s {f['measured_s']:7.3f} s {f['wall_s']:7.3f} s"
        + (f"  ({f['attempts']} grasps)" if f["attempts"] > 1 else "")
    )


FRUIT_HEADER = (
    f"{'fruit':10s} {'planning':>10s} {'upload':>10s} {'computed':>9s} {'measured':>9s} {'diff':>6s} "
    f"{'gripper':>8s} {'fruit':>9s} {'wall':>9s}"
)


def format_cycle(cyc: dict) -> str:
    line = f"cycle {cyc['cycle_id']} {cyc['state']}"
    if cyc.get("reason"):
        line += f" ({cyc['reason']})"
    line += f": {cyc['picked']} picked, {len(cyc['skipped'])} skipped"
    if cyc.get("seconds_per_fruit"):
        line += (
            f"; {cyc['seconds_per_fruit']:.2f} s per fruit ({cyc['fruits_per_hour']:.0f} fruits per hour), "
            f"measured {cyc['measured_s']:.2f} s vs computed {cyc['computed_s']:.2f} s "
            f"({100.0 * (cyc['measured_s'] - cyc['computed_s']) / cyc['computed_s']:+.1f}%); wall clock "
            f"{cyc['wall_seconds_per_fruit']:.2f} s per fruit, exposed planning {cyc['exposed_planning_s']:.3f} s, "
            f"upload {cyc['exposed_upload_s']:.3f} s"
        )
    return line


def cmd_pick(args) -> int:
    with Client(socket_path(args)) as c:
        started = c.call("pick", fruits="all" if args.all or not args.fruits else list(args.fruits))
        out = sys.stderr if args.json else sys.stdout
        print(f"cycle {started['cycle_id']}: {', '.join(started['fruits'])}", file=out)
        print(FRUIT_HEADER, file=out)
        cyc = wait_for_cycle(c, started["cycle_id"], out=out)
    print(json.dumps(cyc) if args.json else format_cycle(cyc))
    return 0 if cyc["state"] == "done" and cyc["picked"] else EXIT_MOTION_FAILED
