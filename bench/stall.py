"""Host stalls against the arm: pickd's real-time process SIGSTOPped at a random point of a motion,
for each duration, N times, on one backend; every run compared with the same motion without a stall.

    python -m bench.stall [--backend sim|mk2-stream|mk2-program|canopen] [--runs 20]
                          [--durations-ms 20,50,100,150,200,400] [--idle] [--seed 0]

Each run: `execute --to-fruit tomato-1` (the default scene's smooth motion), the stall at a random
instant of its start's lead and the motion, then home. Printed per duration: how the runs ended
(done, or the fault's reason), measured over computed, and how far the arm's measured joint
states strayed from the unstalled run's at the same instant of the motion (hardware time from the
motion's onset, interpolated): what a stall within the span must leave unchanged (0.05 deg), and
where a stop beyond it ended relative to the path (the nearest sample of the unstalled run); a
second unstalled run against the first is the comparison's floor (a backend's run-to-run spread).
Where the arm is firmware_sim's (every backend but sim), the same comparison on the arm's own
angles, each physics step (firmware_sim/trace.py): what the links did, not when the host's samples
say they did it (the CAN and MK2 stream states are dated by the tick they answer); and the arm's
own motion time (onset to arrival) over the unstalled run's: a drive that paused shows there, a
late sample does not. After a fault: a reset and the next run. `--idle`: the same stalls with the
arm at rest (no fault may follow).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from daemon.runtime.record import iter_topic, read_records
from firmware_sim.trace import BLOCK_ROWS, read_trace
from tests.support.processes import DaemonProcess, FirmwareProcess

FRUIT = "tomato-1"


def _config(backend: str, fw: FirmwareProcess | None) -> str | None:
    if backend == "sim":
        return None
    if backend == "mk2-stream":
        mk2 = f'[hal.mk2]\nurl = "{fw.device}"\nbaud = 115200\nmode = "stream"\n'
        return f'[hal]\nbackend = "mk2"\n{mk2}[loop]\nrate_hz = 200\n'
    if backend == "mk2-program":
        return f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{fw.device}"\nbaud = 9600\nmode = "program"\n'
    return f'[hal]\nbackend = "canopen"\n[hal.canopen]\ninterface = "slcan"\nchannel = "{fw.device}"\n'


def _firmware(backend: str, trace: Path) -> FirmwareProcess | None:
    if backend == "sim":
        return None
    if backend == "canopen":
        return FirmwareProcess("--can-slcan", "SLCAN", "--trace", str(trace))
    baud = ("--baud", "9600") if backend == "mk2-program" else ()
    return FirmwareProcess("--pty", "PTY", *baud, "--trace", str(trace))


def _from_onset(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times from the motion's onset (the first sample 0.02 deg from the first), and q, from
    0.05 s before it (the wait before a start varies with a stall in it: an upload, a lead)."""
    moved = np.flatnonzero(np.abs(q - q[0]).max(axis=1) > 0.02)
    t = t - (t[moved[0]] if len(moved) else t[0])
    keep = t >= -0.05
    return t[keep], q[keep]


def _states(record_path: str) -> tuple[np.ndarray, np.ndarray]:
    """(hardware time from the motion's onset (s), joint positions (deg)) of a record."""
    deadline = time.monotonic() + 10
    while not (got := read_records(record_path))[1] and time.monotonic() < deadline:
        time.sleep(0.05)
    states = list(iter_topic(got[0], "/joint_states"))
    t = np.array([s["hardware_time_s"] for s in states])
    return _from_onset(t, np.array([s["position_deg"] for s in states]))


def _arm(trace: Path | None, run: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(time from the motion's onset (s), the links' own angles (deg)) over a run's window."""
    if trace is None or "window" not in run:
        return None
    rows = read_trace(str(trace), 5, *run["window"])
    if len(rows) < 10:
        return None
    q = np.degrees(rows[:, 1:])
    # to 0.1 s after the last step away from where it ended: the window's rest before and after
    # the motion varies with the stall, and the comparison wants the instants both runs cover
    moving = np.flatnonzero(np.abs(q - q[-1]).max(axis=1) > 0.02)
    end = min(len(q), moving[-1] + 100) if len(moving) else len(q)
    return _from_onset(rows[:end, 0], q[:end])


def _deviation_deg(run: tuple, ref: tuple) -> float:
    """The largest distance (deg, over joints) between a run's states and the unstalled run's at
    the same instant of the motion, over the instants both cover. The onsets (the first state
    0.02 deg from the start) are found to a state sample, and a stall may fall on one: the clocks
    are aligned by the offset that fits best, searched over +-0.3 s by 1 ms, then by 0.05 ms."""
    t, q = run
    rt, rq = ref

    def worst(offset_s: float) -> float:
        tt = t + offset_s
        keep = (tt >= 0) & (tt <= rt[-1])
        if keep.sum() < len(t) // 2:
            return float("inf")
        at = np.column_stack([np.interp(tt[keep], rt, rq[:, j]) for j in range(rq.shape[1])])
        return float(np.abs(q[keep] - at).max())

    coarse = min(np.arange(-0.3, 0.3, 0.001), key=worst)
    return min(worst(o) for o in np.arange(coarse - 0.001, coarse + 0.001, 0.00005))


def _motion_time_s(run: tuple) -> float:
    """From the onset to the last sample 0.02 deg from where the arm ended (s)."""
    t, q = run
    moving = np.flatnonzero(np.abs(q - q[-1]).max(axis=1) > 0.02)
    return float(t[moving[-1]]) if len(moving) else 0.0


def _off_path_deg(run: tuple, ref: tuple) -> float:
    """Where the arm ended, from the nearest state of the unstalled run (deg, over joints)."""
    return float(np.abs(ref[1] - run[1][-1]).max(axis=1).min())


def _wait_idle(c, timeout_s: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (st := c.call("status"))["state"] not in ("IDLE", "FAULT") and time.monotonic() < deadline:
        time.sleep(0.02)
    return st


def _stall(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    os.kill(pid, signal.SIGCONT)


def one_run(d: DaemonProcess, stall_s: float, rng: random.Random, idle: bool) -> dict:
    """A pick with (or, stall_s = 0, without) a stall; then home again."""
    rt = d.rt_pid()
    with d.client() as c:
        if c.call("status")["state"] == "FAULT":  # a reset the last run could not get
            c.request("reset")
            _wait_idle(c)
            c.request("home")
            _wait_idle(c)
        if idle:
            time.sleep(rng.uniform(0.05, 0.5))
            _stall(rt, stall_s)
            time.sleep(0.3)
            st = c.call("status")
            return {"outcome": "idle held" if st["state"] == "IDLE" else st["state"], "fault": st.get("fault")}
        began_s = time.monotonic()
        plan = c.call("execute", to_fruit=FRUIT)
        # The start lies ahead of the status's clock by this motion's lead (its start's wait): the
        # stall's instant is uniform over the lead and the motion, from the reply on.
        motion = c.call("status").get("motion") or {}
        lead_s = max(-motion.get("elapsed_s", 0.0), 0.0) if motion.get("plan_id") == plan["plan_id"] else 0.0
        at_s = rng.uniform(0.0, lead_s + plan["motion_time_s"]) if stall_s else None
        if stall_s:
            time.sleep(at_s)
            _stall(rt, stall_s)
        # This motion's own end: a stall from its first ticks may hold its start's event back, and
        # the state still IDLE then is the last motion's.
        deadline = time.monotonic() + 30
        while (st := c.call("status")).get("last_result", {}).get("plan_id") != plan["plan_id"]:
            if time.monotonic() > deadline:
                break
            time.sleep(0.02)
        result = st.get("last_result") or {}
        time.sleep(2 * BLOCK_ROWS * 1e-3)  # the arm's trace writes its last steps
        window = (began_s, time.monotonic())
        out = {"outcome": result.get("outcome", st["state"]), "fault": st.get("fault") or result.get("fault")}
        if at_s is not None:
            out["stall_at_s"] = round(at_s, 3)  # after the execute reply (the start's lead included)
        if result.get("computed_s") and result.get("measured_s"):
            out["ratio"] = result["measured_s"] / result["computed_s"]
        out["record"] = result.get("record")
        out["window"] = window
        out["motion_time_s"] = plan["motion_time_s"]
        if st["state"] == "FAULT":
            deadline = time.monotonic() + 10.0  # a stop along the path may take a while to rest
            while (reply := c.request("reset"))["ok"] is not True and time.monotonic() < deadline:
                time.sleep(0.2)
            if reply["ok"] is not True:
                out["reset"] = reply["error"]["message"]  # said in the table; the next run tries again
                return out
            _wait_idle(c)
        home = c.request("home")
        if not home["ok"] and home["error"]["code"] != "nothing_to_do":  # already home: the motion never left
            out["home"] = home["error"]["message"]
        _wait_idle(c)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="sim", choices=("sim", "mk2-stream", "mk2-program", "canopen"))
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--durations-ms", default="20,50,100,150,200,400")
    ap.add_argument("--idle", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    durations = [float(v) * 1e-3 for v in args.durations_ms.split(",")]
    work = Path(tempfile.mkdtemp(prefix="bench-stall-"))
    trace = None if args.backend == "sim" else work / "arm.f64"
    fw = _firmware(args.backend, trace)
    try:
        d = DaemonProcess(work, config=_config(args.backend, fw))
        try:
            with d.client() as c:
                _wait_idle(c)
                span_s = c.call("status").get("loop", {}).get("span_s")
            print(f"backend {args.backend}, span {span_s} s, {args.runs} runs per duration")
            ref = arm_ref = None
            if not args.idle:
                base = one_run(d, 0.0, rng, False)
                ref, arm_ref = _states(base["record"]), _arm(trace, base)
                print(f"unstalled: {base['outcome']}, measured/computed {base.get('ratio', float('nan')):.4f}")
                # The comparison's own floor: a second run without a stall, against the first.
                again = one_run(d, 0.0, rng, False)
                floor = _deviation_deg(_states(again["record"]), ref) if again["outcome"] == "done" else float("nan")
                line = f"unstalled again: {again['outcome']}, states off the first run {floor:.3f} deg"
                if arm_ref is not None and (arm := _arm(trace, again)) is not None:
                    line += f", the arm's own angles {_deviation_deg(arm, arm_ref):.4f} deg"
                print(line + " (the floor)")
            for stall_s in durations:
                runs = [one_run(d, stall_s, rng, args.idle) for _ in range(args.runs)]
                tally: dict[str, int] = {}
                for r in runs:
                    key = r["outcome"] if not r.get("fault") else f"{r['outcome']}: {r['fault']}"
                    key += f" (reset refused: {r['reset']})" if r.get("reset") else ""
                    tally[key] = tally.get(key, 0) + 1
                line = f"{stall_s * 1e3:5.0f} ms  " + "; ".join(f"{n}x {k}" for k, n in sorted(tally.items()))
                ratios = [r["ratio"] for r in runs if "ratio" in r and r["outcome"] == "done"]
                if ratios:
                    line += f"  | done: measured/computed median {statistics.median(ratios):.4f} max {max(ratios):.4f}"
                if ref is not None:
                    # Like with like: a run planned from where a stop left the arm (after a reset,
                    # home is within the settle's counts) may be another motion of the same fruit.
                    same = [
                        r
                        for r in runs
                        if r["outcome"] == "done" and abs(r["motion_time_s"] - base["motion_time_s"]) < 1e-6
                    ]
                    done = sum(r["outcome"] == "done" for r in runs)
                    if len(same) < done:
                        line += f" | compared: {len(same)} of {done} done (the others planned another motion)"
                    devs = [_deviation_deg(_states(r["record"]), ref) for r in same]
                    if devs:
                        line += f", states off the unstalled run max {max(devs):.3f} deg"
                    arms = [_arm(trace, r) for r in same] if arm_ref is not None else []
                    arms = [a for a in arms if a is not None]
                    if arms:
                        line += f", the arm's own angles max {max(_deviation_deg(a, arm_ref) for a in arms):.4f} deg"
                        took = [_motion_time_s(a) / _motion_time_s(arm_ref) for a in arms]
                        line += f" and its own motion time over the unstalled max {max(took):.4f}"
                    ends = [_off_path_deg(_states(r["record"]), ref) for r in runs if r["outcome"] == "fault"]
                    if ends:
                        line += f" | faults: at rest {max(ends):.3f} deg from the path at most"
                        at = [r["stall_at_s"] for r in runs if r["outcome"] == "fault" and "stall_at_s" in r]
                        line += f", stalled at {', '.join(f'{a:.3f}' for a in at)} s"
                print(line, flush=True)
                print(
                    json.dumps(
                        {
                            "stall_ms": stall_s * 1e3,
                            "runs": [{k: v for k, v in r.items() if k not in ("record", "window")} for r in runs],
                        }
                    )
                )
        finally:
            d.stop()
    finally:
        if fw is not None:
            fw.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
