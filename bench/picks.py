"""Picks over the simulated MK2 on a pty in stream mode, with CPU hogs beside pickd: measured
against computed motion time, and the ticks the stream skipped (the controller sees them as
sequence gaps).

    python -m bench.picks [--picks 10] [--hogs 2] [--rate 200] [--baud 115200] [--write-docs]
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import sys
import tempfile
from pathlib import Path

from bench.loop import firmware_on_pty, pickd
from daemon.cli.client import Client
from daemon.cli.daemon_verbs import wait_for_motion
from tests.support.hogs import cpu_hogs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--picks", type=int, default=10)
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--baud", type=int, default=115200)
    ap.add_argument("--priority", type=int, default=50)
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-picks-"))
    rows = []
    with contextlib.ExitStack() as stack:
        device = stack.enter_context(firmware_on_pty(max(args.priority - 1, 1)))
        config = (
            f'[loop]\nrate_hz = {args.rate:g}\nrealtime_priority = {args.priority}\n[hal]\nbackend = "mk2"\n'
            f'[hal.mk2]\nurl = "{device}"\nbaud = {args.baud}\nmode = "stream"\n'
        )
        sock = stack.enter_context(pickd(work, config, privileged=True))
        stack.enter_context(cpu_hogs(args.hogs, 3600))
        targets = ["tomato-2", "tomato-1", "tomato-3", None]  # None: home
        with Client(sock) as c:
            skipped0 = c.call("status")["hal"]["link"].get("skipped_ticks", 0)
            for i in range(args.picks):
                target = targets[i % len(targets)]
                plan = c.call("home") if target is None else c.call("execute", to_fruit=target, seed=i)
                result = wait_for_motion(c, plan["plan_id"], out=open("/dev/null", "w"))
                link = c.call("status")["hal"]["link"]
                skipped = link.get("skipped_ticks", 0)
                rows.append((target or "home", result, skipped - skipped0))
                skipped0 = skipped
                print(
                    f"  {target or 'home'}: {result['outcome']} computed {result['computed_s']:.3f} s measured "
                    f"{result['measured_s'] or float('nan'):.3f} s, skipped ticks {rows[-1][2]}",
                    file=sys.stderr,
                )
            st = c.call("status")
    shutil.rmtree(work, ignore_errors=True)
    lines = ["| pick | outcome | computed (s) | measured (s) | diff | skipped ticks |", "|---|---|---|---|---|---|"]
    for name, r, skipped in rows:
        diff = 100.0 * (r["measured_s"] / r["computed_s"] - 1) if r["measured_s"] else float("nan")
        lines.append(
            f"| {name} | {r['outcome']} | {r['computed_s']:.3f} | {r['measured_s'] or float('nan'):.3f} | "
            f"{diff:+.1f}% | {skipped} |"
        )
    lp = st["loop"]
    footer = (
        f"\nTotal skipped ticks {sum(s for *_, s in rows)} in {len(rows)} picks; loop {lp['scheduling']}, "
        f"{lp['ticks']} ticks, {lp['missed_deadlines']} missed deadlines, "
        f"lateness p99 {lp['lateness_p99_us']:.0f} "
        f"us, tick work p99 {lp['work_p99_us']:.0f} us.\n"
    )
    from bench.docs import publish

    publish(
        "picks",
        f"python -m bench.picks --picks {args.picks} --hogs {args.hogs} --rate {args.rate:g} --baud "
        f"{args.baud} --write-docs",
        "\n".join(lines),
        args.write_docs,
        footer=footer,
    )


if __name__ == "__main__":
    main()
