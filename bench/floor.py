"""The platform's floor for a real-time loop: a SCHED_FIFO sleeper that does nothing else.

    python -m bench.floor --seconds 60 [--rate 250] [--priority 50]   # prints one JSON object

Measured beside the same load as pickd's loop (bench.loop, backend "floor"), it shows what the
machine itself (its kernel, the hypervisor's steal time) does to a wake-up, so pickd's figures can
be read against it. Steal is /proc/stat's steal time over the run; every wake-up later than
`--stall-ms` is listed with the steal its CPUs saw across that period (the counters are read
before each sleep, ~20 us).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from tests.support.steal import TICK_S, steal_s, steal_ticks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--priority", type=int, default=50)
    ap.add_argument("--stall-ms", type=float, default=5.0, help="list wake-ups later than this")
    args = ap.parse_args()
    sched = "normal"
    if args.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            sched = f"SCHED_FIFO {args.priority}"
        except PermissionError:
            pass
    period = int(round(1e9 / args.rate))
    n = int(args.seconds * args.rate)
    late = np.zeros(n, dtype=np.int64)
    missed = 0
    steal0 = steal_s()
    stall_ns = int(args.stall_ms * 1e6)
    stalls = []  # (lateness ms, the most steal one CPU saw across the period ms)
    deadline = time.monotonic_ns() + period
    for i in range(n):
        before = steal_ticks()
        delay = (deadline - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic_ns()
        late[i] = now - deadline
        if late[i] > stall_ns:
            stolen = max((b - a for a, b in zip(before, steal_ticks(), strict=True)), default=0)
            stalls.append((round(late[i] * 1e-6, 1), round(stolen * TICK_S * 1e3, 1)))
        deadline += period
        if now > deadline:
            skipped = (now - deadline) // period + 1
            missed += int(skipped)
            deadline += skipped * period
    us = late / 1000.0
    print(
        json.dumps(
            {
                "scheduling": sched,
                "ticks": n,
                "missed_deadlines": missed,
                "lateness_p50_us": float(np.percentile(us, 50)),
                "lateness_p99_us": float(np.percentile(us, 99)),
                "lateness_max_us": float(us.max()),
                "late_over_1ms": int((us > 1000).sum()),
                "steal_s": round(steal_s() - steal0, 2),
                "stalls_ms": stalls,  # [lateness, steal on the CPU that saw most] per stall
            }
        )
    )


if __name__ == "__main__":
    main()
