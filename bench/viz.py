"""The live view's cost to the real-time loop: pickd with `[viz]` off, then on with a client.

    python -m bench.viz [--seconds 60] [--hogs 2] [--rate-hz 30] [--write-docs]

Each row starts a real pickd (sim backend, SCHED_FIFO where permitted) and runs picks back to back
(execute to alternating fruits) for `--seconds`, with `--hogs` CPU-bound processes beside it.
Row "on": the live view serves on a free port and a WebSocket client (in this process) subscribes
to every channel it advertises and reads everything. Figures are pickd's own loop figures
(`pickctl status`: lateness = wake-up minus deadline, work = the tick's duration, missed
deadlines) and the messages the client received. Compare the rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import re
import tempfile
import threading
import time
from pathlib import Path

from bench.loop import pickd
from daemon.cli.client import Client, DaemonError
from daemon.cli.daemon_verbs import wait_for_motion
from tests.support.hogs import cpu_hogs


def _client(port: int, stop: threading.Event, counts: dict) -> None:
    import websockets

    async def run() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            subscribed = False
            while not stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(m, bytes):
                    counts["messages"] += 1
                    counts["bytes"] += len(m)
                    continue
                msg = json.loads(m)
                if msg["op"] == "advertise" and not subscribed:
                    subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(msg["channels"], 1)]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    counts["channels"] = len(subs)
                    subscribed = True

    asyncio.run(run())


def _picks(sock: Path, stop: threading.Event, counts: dict) -> None:
    fruits = ["tomato-1", "tomato-3", "tomato-2"]
    with Client(sock, timeout_s=60) as c:
        i = 0
        while not stop.is_set():
            try:
                plan = c.call("execute", to_fruit=fruits[i % len(fruits)])
                r = wait_for_motion(c, plan["plan_id"], out=io.StringIO())
                counts["picks"] += 1 if r.get("outcome") == "done" else 0
            except DaemonError as exc:
                counts["failed"] += 1
                counts["last_error"] = str(exc)
                time.sleep(0.2)
            i += 1


def measure(view: bool, seconds: float, hogs: int, rate_hz: float) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench-viz-"))
    config = f"[viz]\nenabled = {'true' if view else 'false'}\nport = 0\nrate_hz = {rate_hz:g}\n"
    counts = {"picks": 0, "failed": 0, "messages": 0, "bytes": 0, "channels": 0}
    with contextlib.ExitStack() as stack:
        sock = stack.enter_context(pickd(work, config, privileged=True))
        stop = threading.Event()
        threads = []
        if view:
            port = int(re.search(r"ws://127\.0\.0\.1:(\d+)", (work / "pickd.log").read_text()).group(1))
            threads.append(threading.Thread(target=_client, args=(port, stop, counts), daemon=True))
        threads.append(threading.Thread(target=_picks, args=(sock, stop, counts), daemon=True))
        if hogs:
            stack.enter_context(cpu_hogs(hogs, seconds + 60))
        for t in threads:
            t.start()
        time.sleep(seconds)
        with Client(sock) as c:
            st = c.call("status")
        stop.set()
        for t in threads:
            t.join(timeout=60)
    return {"view": "on, 1 client" if view else "off", **st["loop"], **counts, "state": st["state"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--rate-hz", type=float, default=30.0, help="the view's rate ([viz] rate_hz)")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    rows = [measure(view, args.seconds, args.hogs, args.rate_hz) for view in (False, True, False, True)]
    lines = [
        "| live view | ticks | lateness p50 / p99 / max (us) | missed deadlines | tick work p50 / p99 (us) | "
        "picks | messages to the client (kB) | state after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['view']} | {r['ticks']} | {r['lateness_p50_us']:.0f} / {r['lateness_p99_us']:.0f} / "
            f"{r['lateness_max_us']:.0f} | {r['missed_deadlines']} | {r['work_p50_us']:.0f} / "
            f"{r['work_p99_us']:.0f} | {r['picks']} | {r['messages']} ({r['bytes'] / 1000:.0f}) | {r['state']} |"
        )
    from bench.docs import publish

    publish(
        "viz",
        f"python -m bench.viz --seconds {args.seconds:g} --hogs {args.hogs} --rate-hz {args.rate_hz:g} --write-docs",
        "\n".join(lines),
        args.write_docs,
        machine_note=f"{args.hogs} CPU hogs beside pickd, picks back to back; rows alternate off / on",
    )


if __name__ == "__main__":
    main()
