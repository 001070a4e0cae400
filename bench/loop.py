"""Real-time loop benchmark: pickd's tick timing, idle and under load, as pickd runs it.

    python -m bench.loop [--seconds 60] [--rate 250] [--priority 50] [--hogs 2]
                         [--backends floor,sim,mk2-stream] [--sched fifo,normal] [--loads idle,load]
                         [--cpu auto,none] [--write-docs]

Every row starts a real pickd (its real-time process, the simulated MK2 as a process of its own
for `sim`, or `python -m firmware_sim --pty` behind the `mk2` stream backend at 230400 baud) and
runs it for `--seconds`. Load "idle": the arm is held. Load "load": plans are computed back to
back through the control socket (the planning worker at nice 0) while `--hogs` CPU-bound
processes at normal priority run beside it (the cart's vision system). "fifo" asks for
SCHED_FIFO `--priority` (as the systemd unit permits); "normal" runs pickd without real-time
privileges (setpriv drops CAP_SYS_NICE and CAP_IPC_LOCK), as an unprivileged user would.

`--cpu` runs each pickd row with those `[loop] cpu` settings (daemon/rt/cpus.py): "auto" (the
default: the real-time process and the simulated controller on the last CPU, the rest of pickd off
it), "none" (the kernel places everything), or a CPU number.

Backend "floor" is no pickd at all: bench.floor's bare SCHED_FIFO sleeper beside the same hogs,
what the machine does to any real-time wake-up (on a virtual machine: the hypervisor's steal).

Figures are pickd's own (`pickctl status`): every tick since start, lateness = wake-up minus
deadline, work = the tick's own duration, a missed deadline = a deadline skipped because a tick
ended after it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from daemon.cli.client import Client, DaemonError, DaemonUnreachable
from daemon.cli.daemon_verbs import wait_for_socket
from tests.support.hogs import cpu_hogs

BIN = Path(sys.executable).parent


@contextlib.contextmanager
def firmware_on_pty(priority: int, *flags: str):
    """`python -m firmware_sim --pty` at a real-time priority, with any further flags; its device."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--pty", "--realtime-priority", str(priority), *flags],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        kind, device = proc.stdout.readline().split()
        yield device
    finally:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def pickd(work: Path, config: str, privileged: bool):
    (work / "pickd.toml").write_text(config)
    sock = work / "pickd.sock"
    prefix = [] if privileged else ["setpriv", "--bounding-set", "-sys_nice,-ipc_lock"]
    log = open(work / "pickd.log", "wb")
    proc = subprocess.Popen(
        prefix
        + [
            str(BIN / "pickd"),
            "--config",
            str(work / "pickd.toml"),
            "--socket",
            str(sock),
            "--record-dir",
            str(work / "records"),
            "--state-dir",
            str(work / "state"),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        try:
            wait_for_socket(sock, proc)
        except DaemonUnreachable as exc:
            raise RuntimeError(f"{exc}: {(work / 'pickd.log').read_text()[-2000:]}") from None
        yield sock
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def plan_back_to_back(sock: Path, stop: threading.Event, counts: dict) -> None:
    fruits = ["tomato-1", "tomato-3", "tomato-2"]
    with Client(sock) as c:
        i = 0
        while not stop.is_set():
            try:
                c.call("plan", to_fruit=fruits[i % len(fruits)], seed=i)
                counts["plans"] += 1
            except DaemonError as exc:
                counts["failed"] += 1
                counts["last_error"] = str(exc)
            except DaemonUnreachable:
                return  # pickd is being stopped at the end of the row
            i += 1


def measure_floor(sched: str, load: str, seconds: float, rate_hz: float, priority: int, hogs: int) -> dict:
    """The platform's floor: bench.floor's bare sleeper beside the same hogs (no planning: no pickd)."""
    with contextlib.ExitStack() as stack:
        if load == "load":
            stack.enter_context(cpu_hogs(hogs, seconds + 60))
        prefix = [] if sched == "fifo" else ["setpriv", "--bounding-set", "-sys_nice,-ipc_lock"]
        out = subprocess.run(
            prefix
            + [
                sys.executable,
                "-m",
                "bench.floor",
                "--seconds",
                str(seconds),
                "--rate",
                str(rate_hz),
                "--priority",
                str(priority),
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    r = json.loads(out)
    return {
        "backend": f"floor (bare sleeper; steal {r['steal_s']:.2f} s)",
        "sched": r["scheduling"],
        "load": "idle" if load == "idle" else f"{hogs} hogs",
        "all_ticks": r["ticks"],
        "plans": 0,
        "work_p50_us": 0.0,
        "work_p99_us": 0.0,
        "work_max_us": 0.0,
        "state": "-",
        **r,
    }


def measure(
    backend: str, sched: str, load: str, seconds: float, rate_hz: float, priority: int, hogs: int, cpu: str = "auto"
) -> dict:
    if backend == "floor":
        return measure_floor(sched, load, seconds, rate_hz, priority, hogs)
    work = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    prio = priority if sched == "fifo" else 0
    cpu_value = cpu if cpu.isdigit() else f'"{cpu}"'
    config = f"[loop]\nrate_hz = {rate_hz:g}\nrealtime_priority = {prio}\ncpu = {cpu_value}\n"
    with contextlib.ExitStack() as stack:
        if backend == "mk2-stream":
            device = stack.enter_context(firmware_on_pty(max(priority - 1, 1)))
            config += f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{device}"\nbaud = 230400\nmode = "stream"\n'
        sock = stack.enter_context(pickd(work, config, privileged=sched == "fifo"))
        counts = {"plans": 0, "failed": 0}
        stop = threading.Event()
        planner = None
        if load == "load":
            stack.enter_context(cpu_hogs(hogs, seconds + 120))
            planner = threading.Thread(target=plan_back_to_back, args=(sock, stop, counts), daemon=True)
            planner.start()
        with Client(sock) as c:
            start = c.call("status")["loop"]
        time.sleep(seconds)
        with Client(sock) as c:  # a fresh connection: pickd closes one idle for server.idle_timeout_s
            st = c.call("status")
        stop.set()
        if planner:
            planner.join(timeout=30)
    if st["state"] == "FAULT":
        print(f"  fault: {st.get('fault')} (log kept in {work})", file=sys.stderr)
    else:
        shutil.rmtree(work, ignore_errors=True)
    lp = st["loop"]
    placed = "" if cpu == "none" else f", on CPU {','.join(map(str, lp.get('cpus') or []))}"
    return {
        "backend": backend,
        "sched": lp["scheduling"] + placed,
        "load": "idle" if load == "idle" else f"plans back to back + {hogs} hogs",
        "ticks": lp["ticks"] - start["ticks"],
        "all_ticks": lp["ticks"],
        **lp,
        **counts,
        "state": st["state"],
        "fault": st.get("fault"),
    }


def _print_row(backend: str, r: dict) -> None:
    print(
        f"  {backend} {r['sched']} {r['load']}: {r['all_ticks']} ticks, missed {r['missed_deadlines']}, "
        f"lateness p99 {r['lateness_p99_us']:.0f} us (max {r['lateness_max_us']:.0f}), "
        f"work p99 {r['work_p99_us']:.0f} us, {r['plans']} plans, state {r['state']}",
        file=sys.stderr,
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the loop (rows 'fifo')")
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--backends", default="floor,sim,mk2-stream", help="floor: the platform's own (bench.floor)")
    ap.add_argument("--sched", default="fifo,normal")
    ap.add_argument("--loads", default="idle,load")
    ap.add_argument("--cpu", default="auto", help="[loop] cpu settings to run each row with: auto, none, a CPU")
    ap.add_argument("--write-docs", action="store_true")
    ap.add_argument("--section", default="loop", help="the docs/benchmarks.md section to write")
    args = ap.parse_args()
    rows = []
    for backend in args.backends.split(","):
        for sched in args.sched.split(","):
            for load in args.loads.split(","):
                for cpu in ["-"] if backend == "floor" else args.cpu.split(","):
                    r = measure(backend, sched, load, args.seconds, args.rate, args.priority, args.hogs, cpu)
                    rows.append(r)
                    _print_row(backend, r)
    lines = [
        "| backend | scheduling | load | ticks | lateness p50 / p99 / max (us) | missed deadlines | "
        "tick work p50 / p99 / max (us) | plans | state after |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['backend']} | {r['sched']} | {r['load']} | {r['all_ticks']} | {r['lateness_p50_us']:.0f} / "
            f"{r['lateness_p99_us']:.0f} / {r['lateness_max_us']:.0f} | {r['missed_deadlines']} | "
            f"{r['work_p50_us']:.0f} / {r['work_p99_us']:.0f} / {r['work_max_us']:.0f} | {r['plans']} | "
            f"{r['state']} |"
        )
    from bench.docs import publish

    publish(
        args.section,
        f"python -m bench.loop --seconds {args.seconds:g} --rate {args.rate:g} --priority "
        f"{args.priority} --hogs {args.hogs} --backends {args.backends} --sched {args.sched} "
        f"--loads {args.loads}"
        + (f" --cpu {args.cpu}" if args.cpu != "auto" else "")
        + " --write-docs"
        + (f" --section {args.section}" if args.section != "loop" else ""),
        "\n".join(lines),
        args.write_docs,
    )


if __name__ == "__main__":
    main()
