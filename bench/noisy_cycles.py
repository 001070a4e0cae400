"""Chained pick cycles in program mode through a noisy line, beside CPU hogs (issue #30's campaign):
pickd on `python -m firmware_sim --pty` at 9600 baud, the default scene's cycle again and again,
the controller corrupting and dropping frames and lines both ways.

    python -m bench.noisy_cycles [--cycles 500] [--corrupt 0.05] [--drop 0.02] [--hogs 2] [--seed 0] [--keep DIR]

Per run: cycles done and faulted (each fault's reason), and the driver's link counters at the end
(replies discarded by number, answers incomplete, lines sent again, checksum refusals, timeouts).
A fault resets pickd and the campaign goes on; the exit code is 1 when any cycle faulted.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

from bench.cycle import _wait_idle_setup
from bench.loop import firmware_on_pty, pickd
from daemon.cli.client import Client
from daemon.cli.daemon_verbs import wait_for_cycle
from tests.support.hogs import cpu_hogs

LINK_KEYS = (
    "replies_discarded",
    "replies_incomplete",
    "line_resends",
    "checksum_retries",
    "timeouts",
    "garbled",
    "answers_recovered",
    "lines_lost",
    "unknown_items",
)


def noisy_flags(corrupt: float, drop: float, seed: int) -> tuple[str, ...]:
    """firmware_sim's noise, both ways, numbered reply lines included."""
    return (
        *("--corrupt", str(corrupt), "--corrupt-input", str(corrupt), "--drop", str(drop)),
        *("--drop-input", str(drop), "--noisy-replies", "--seed", str(seed)),
    )


def _reset(c: Client, patience_s: float = 20.0) -> None:
    """The reset, asked again while refused (the link recovering, the arm not yet at rest)."""
    deadline = time.monotonic() + patience_s
    while not (reply := c.request("reset"))["ok"]:
        if time.monotonic() > deadline or reply["error"]["code"] != "reset_refused":
            raise RuntimeError(f"reset refused for {patience_s:g} s: {reply['error']['message']}")
        time.sleep(0.3)


def _wait_idle(c: Client, patience_s: float = 20.0) -> None:
    deadline = time.monotonic() + patience_s
    while (state := c.call("status")["state"]) != "IDLE":
        if time.monotonic() > deadline:
            raise RuntimeError(f"pickd not IDLE {patience_s:g} s after a faulted cycle: {state}")
        time.sleep(0.2)


def campaign(cycles: int, corrupt: float, drop: float, hogs: int, seed: int, keep: Path | None = None) -> dict:
    faults: list[str] = []
    done = 0
    started = time.monotonic()
    with contextlib.ExitStack() as stack:
        tmp = str(keep) if keep is not None else stack.enter_context(tempfile.TemporaryDirectory())
        Path(tmp).mkdir(parents=True, exist_ok=True)
        device = stack.enter_context(firmware_on_pty(49, *noisy_flags(corrupt, drop, seed)))
        hal = f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{device}"\nbaud = 9600\nmode = "program"\n'
        sock = stack.enter_context(pickd(Path(tmp), hal, privileged=True))
        if hogs:
            stack.enter_context(cpu_hogs(hogs, seconds=24 * 3600))
        quiet = stack.enter_context(open("/dev/null", "w"))
        with Client(sock, timeout_s=30) as c:
            _wait_idle_setup(c)
            for k in range(cycles):
                cyc = wait_for_cycle(c, c.call("pick", fruits="all")["cycle_id"], out=quiet, poll_s=0.2)
                if cyc["state"] == "done" and not [f for f in cyc["fruits"] if f["outcome"] == "fault"]:
                    done += 1
                else:
                    faults.append(f"cycle {k}: {cyc['state']}: {cyc.get('reason')}")
                    print(faults[-1], file=sys.stderr, flush=True)
                    if c.call("status")["state"] == "FAULT":
                        _reset(c)
                    _wait_idle(c)  # a faulted cycle's stop may still be braking
                if (k + 1) % 10 == 0:
                    print(f"{k + 1} cycles, {len(faults)} faulted, {time.monotonic() - started:.0f} s", file=sys.stderr)
            link = c.call("status")["hal"].get("link") or {}
    return {
        "cycles": cycles,
        "done": done,
        "faults": faults,
        "link": {k: link.get(k, 0) for k in LINK_KEYS},
        "line_version": link.get("line_version"),
        "elapsed_s": round(time.monotonic() - started, 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--corrupt", type=float, default=0.05, help="fraction of frames and lines corrupted, each way")
    ap.add_argument("--drop", type=float, default=0.02, help="fraction of frames and lines dropped, each way")
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="keep pickd's log and records in this directory")
    args = ap.parse_args()
    r = campaign(args.cycles, args.corrupt, args.drop, args.hogs, args.seed, args.keep)
    print(f"{r['done']} of {r['cycles']} chained cycles done in {r['elapsed_s']} s (line version {r['line_version']})")
    print("link: " + ", ".join(f"{k} {v}" for k, v in r["link"].items()))
    for f in r["faults"]:
        print(f"- {f}")
    return 0 if not r["faults"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
