"""Real-time loop benchmark: tick lateness (jitter) and missed deadlines at 250 Hz.

    python -m bench.loop [--seconds 60] [--rate 250] [--write-docs]

Runs pickd's own pieces in one process, as pickd does: the simulated MK2 behind the HAL, the
supervisor's tick in the real-time loop on the monotonic clock, and the planning worker process.
Phase "idle": the loop holds the arm. Phase "planning": a server-side thread asks the worker for
plans back to back (the default scene's fruits and home, alternately) while the loop runs.
Lateness is the tick's start minus its absolute deadline.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np

from daemon.clock import MonotonicClock
from daemon.loop import RealTimeLoop
from daemon.pick import FruitTarget, JointTarget
from daemon.planworker import PlanningWorker
from daemon.robot import default_profile
from daemon.scene import default_scene
from daemon.supervisor import Supervisor
from hal import open_hardware


def measure(seconds: float, rate_hz: float, planning: bool, priority: int):
    profile = default_profile()
    hal = open_hardware("sim", profile)
    hal.configure()
    hal.activate()
    worker = PlanningWorker(None, 0.01, 2.0)
    worker.warm_up()
    sup = Supervisor(profile, default_scene(), hal, worker)
    durations: list[int] = []
    clock = MonotonicClock()

    def tick(now):
        sup.tick(now)
        durations.append(clock.now_ns() - now)

    loop = RealTimeLoop(tick, rate_hz, clock, max_consecutive_overruns=10 ** 9, history=int(seconds * rate_hz) + 10,
                        realtime_priority=priority)
    loop.start()
    while sup.hold_rad is None:
        time.sleep(0.01)
    plans = 0
    stop = threading.Event()

    def plan_back_to_back():
        nonlocal plans
        targets = [FruitTarget("tomato-1"), FruitTarget("tomato-3"), JointTarget(np.radians([60, -60, 60, 90, 0]))]
        i = 0
        while not stop.is_set():
            sup.plan(targets[i % len(targets)], seed=i)
            plans += 1
            i += 1

    loop.lateness_ns.clear()
    durations.clear()
    start_ticks, start_missed = loop.ticks, loop.missed
    planner = threading.Thread(target=plan_back_to_back, daemon=True) if planning else None
    if planner:
        planner.start()
    time.sleep(seconds)
    stop.set()
    if planner:
        planner.join()
    loop.stop()
    late = np.array(loop.lateness_ns, dtype=float) / 1000.0
    dur = np.array(durations, dtype=float) / 1000.0
    worker.shutdown()
    hal.shutdown()
    return {
        "phase": ("planning back to back" if planning else "idle") + f", {loop.scheduling}",
        "ticks": loop.ticks - start_ticks,
        "p50": np.percentile(late, 50), "p99": np.percentile(late, 99), "max": late.max(),
        "missed": loop.missed - start_missed, "overruns": loop.overruns,
        "tick_p50": np.percentile(dur, 50), "tick_p99": np.percentile(dur, 99), "plans": plans,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the loop thread (0: normal)")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    sys.setswitchinterval(0.0005)  # as pickd does
    rows = [measure(args.seconds, args.rate, planning, prio) for prio in sorted({0, args.priority})
            for planning in (False, True)]
    lines = ["| phase | ticks | lateness p50 / p99 / max (us) | missed deadlines | tick work p50 / p99 (us) | plans |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['phase']} | {r['ticks']} | {r['p50']:.0f} / {r['p99']:.0f} / {r['max']:.0f} | {r['missed']} | "
                     f"{r['tick_p50']:.0f} / {r['tick_p99']:.0f} | {r['plans']} |")
    from bench.docs import publish
    publish("loop", f"python -m bench.loop --seconds {args.seconds:g} --rate {args.rate:g} --priority {args.priority} "
                    "--write-docs", "\n".join(lines), args.write_docs)


if __name__ == "__main__":
    main()
