"""The CAN start, as the README starts it: `python -m firmware_sim --can-slcan`, then pickd with
`[hal] backend = "canopen"`, `interface = "slcan"` and every other setting at its shipped default
(the drives' SYNC watchdog among them: 12 periods, 48 ms). N starts; each must reach IDLE and stay
there `--hold-s` (and, with `--pick`, then pick a fruit).

    python -m bench.can_start [--starts 20] [--hold-s 60] [--hogs 0] [--pick]

Prints each start's outcome (idle held, or the fault and when it came after `ready`) and the tally.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from tests.support.hogs import cpu_hogs
from tests.support.processes import DaemonProcess, FirmwareProcess


def _config(device: str) -> str:
    return f'[hal]\nbackend = "canopen"\n[hal.canopen]\ninterface = "slcan"\nchannel = "{device}"\n'


def one_start(work: Path, hold_s: float, pick: bool) -> dict:
    fw = FirmwareProcess("--can-slcan", "SLCAN")
    try:
        d = DaemonProcess(work, config=_config(fw.device))
        try:
            t0 = time.monotonic()
            with d.client() as c:
                while (st := c.call("status"))["state"] not in ("IDLE", "FAULT") and time.monotonic() - t0 < 30:
                    time.sleep(0.05)
                if st["state"] != "IDLE":
                    return {"outcome": st["state"], "fault": st.get("fault"), "after_s": time.monotonic() - t0}
                reached_s = time.monotonic() - t0
                while time.monotonic() - t0 < reached_s + hold_s:
                    st = c.call("status")
                    if st["state"] != "IDLE":
                        return {"outcome": "lost idle", "fault": st.get("fault"), "after_s": time.monotonic() - t0}
                    time.sleep(0.2)
            out = {"outcome": "idle held", "reached_s": round(reached_s, 3)}
            if pick:
                r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
                res = json.loads(r.stdout) if r.returncode == 0 else {"outcome": r.stderr.strip()}
                out["pick"] = res.get("outcome")
                if res.get("measured_s"):
                    out["pick_off_pct"] = round(100 * (res["measured_s"] / res["computed_s"] - 1), 2)
            return out
        finally:
            d.stop()
    finally:
        fw.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--hold-s", type=float, default=60.0)
    ap.add_argument("--hogs", type=int, default=0, help="CPU-bound processes beside it")
    ap.add_argument("--pick", action="store_true", help="then pick a fruit (execute --to-fruit tomato-2)")
    args = ap.parse_args()
    results = []
    with cpu_hogs(args.hogs, seconds=args.starts * (args.hold_s + 30)):
        for k in range(args.starts):
            with tempfile.TemporaryDirectory(prefix="pickd-can-") as tmp:
                r = one_start(Path(tmp), args.hold_s, args.pick)
            results.append(r)
            print(f"start {k + 1:2d}: {json.dumps(r)}", flush=True)
    held = sum(r["outcome"] == "idle held" for r in results)
    picked = sum(r.get("pick") == "done" for r in results)
    print(
        f"{held} of {len(results)} starts reached IDLE and held it {args.hold_s:g} s"
        + (f"; {picked} picks done" if args.pick else "")
    )
    return 0 if held == len(results) and (not args.pick or picked == len(results)) else 1


if __name__ == "__main__":
    raise SystemExit(main())
