"""Seconds per fruit: the whole pick cycle (transfer, approach, grasp, detach, retreat, drop) run by
pickd, on the default scene and on generated plant scenes with 4-8 fruits and a crate, in the sim
backend and in program mode over the simulated MK2 on a pty (9600 baud).

    python -m bench.cycle [--scenes 20] [--program-scenes 5] [--planned-only] [--write-docs]

First, planned alone (no pickd): every scene's cycle with the motions that each stop (`[cycle]
flow = false`, the paper's way) and flowing (the default: the arm still only where the gripper
acts), seconds per fruit of each, and the flowing cycle over its lower bound (`lower_bound_s`:
eq. 13 between the poses where the arm must be still, their settles, the gripper's times).

Per scene: fruits picked and skipped, seconds per fruit (computed, measured by the arm's and the
gripper's own clocks, and the wall clock), what the arm waited for (exposed planning and upload,
as a share of the cycle), fruits per hour. Medians over the scenes below each table.

Each scene's cycle starts once pickd is ready as it is on the cart between two plants: in program
mode, once the driver's idle set-up is done (the controller's queue cleared, the first vectors
defined, the line's rate measured: `line_factor` in the link's status, about a second after pickd
starts). A cycle asked for earlier waits behind that set-up (measured up to ~0.3 s: the lines in
flight then are answered first).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.loop import firmware_on_pty, pickd
from daemon.cli.client import Client
from daemon.cli.daemon_verbs import wait_for_cycle
from daemon.core.scene import default_scene
from daemon.core.scenegen import plant_scene


def run_scene(scene, backend: str, work: Path) -> dict:
    path = work / f"{scene.name}.json"
    path.write_text(json.dumps(scene.to_dict()))
    with contextlib.ExitStack() as stack:
        if backend == "program":
            device = stack.enter_context(firmware_on_pty(49))
            hal = (
                f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{device}"\nbaud = 9600\nmode = "program"\n'
                "reply_timeout_s = 0.3\n"
            )
        else:
            hal = '[hal]\nbackend = "sim"\n'
        sock = stack.enter_context(pickd(work, f'{hal}[scene]\nfile = "{path}"\n', privileged=True))
        with Client(sock, timeout_s=30) as c:
            if backend == "program":
                _wait_idle_setup(c)
            started = c.call("pick", fruits="all")
            with open("/dev/null", "w") as quiet:
                cyc = wait_for_cycle(c, started["cycle_id"], out=quiet, poll_s=0.2)
    cyc["fruits_in_scene"] = len(scene.fruits)
    return cyc


def _wait_idle_setup(c, timeout_s: float = 15.0) -> None:
    """Until the program-mode driver has measured its line (its idle set-up is then done)."""
    deadline = time.monotonic() + timeout_s
    while "line_factor" not in (c.call("status")["hal"].get("link") or {}):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the mk2 driver did not finish its idle set-up within {timeout_s:g} s")
        time.sleep(0.1)


def _checked(planner, cycle, scene, dt_s: float = 0.004) -> tuple[float, float, float, float]:
    """Every flowing motion of the cycle sampled at the loop period (250 Hz): the smallest
    clearance in its world under dense sampling (m; every 0.5 deg between samples), the largest
    velocity and acceleration over the joints' bounds, the largest TCP distance from the
    Cartesian line over the approach's last and the retreat's first straight_m (m)."""
    import numpy as np

    from tests.conftest import dense_min_distance

    p = planner.profile
    left = [f.name for f in scene.fruits]
    clear, v_ratio, a_ratio, dev = np.inf, 0.0, 0.0, 0.0
    for fc in cycle.fruits:
        others = tuple(n for n in left if n != fc.fruit)
        for m in fc.motions:
            carried = any(k in ("detach", "retreat", "to-drop") for k in m.kind.split("+"))
            world = planner.planner(others, fc.fruit if carried else None).world
            traj = m.plan.trajectory
            t = np.append(np.arange(0.0, traj.motion_time_s, dt_s), traj.motion_time_s)
            q, qd, qdd = traj.sample(t)
            clear = min(clear, dense_min_distance(world, q, step_deg=0.5)[0])
            v_ratio = max(v_ratio, float(np.max(np.abs(qd) / p.velocity_max_rad_s)))
            a_ratio = max(a_ratio, float(np.max(np.abs(qdd) / p.acceleration_max_rad_s2)))
            st = m.stretch
            if st is not None:
                tcp, _ = planner.kin.tcp(q)
                near = np.linalg.norm(tcp - st.grasp_m, axis=1) <= planner.cycle.straight_m
                ab = st.to_m - st.from_m
                u = np.clip((tcp[near] - st.from_m) @ ab / (ab @ ab), 0.0, 1.0)
                d = np.linalg.norm(tcp[near] - (st.from_m + u[:, None] * ab), axis=1)
                dev = max(dev, float(d.max(initial=0.0)))
        left.remove(fc.fruit)
    return clear, v_ratio, a_ratio, dev


def planned_table(scenes) -> str:
    """Seconds per fruit stopping and flowing, planned from home in one run, and the flowing
    cycle over its lower bound, each flowing motion checked at the loop rate; medians below."""
    from daemon.core.cycle import CyclePlanner, CycleSettings
    from mk2spec.robot.profile import default_profile

    profile = default_profile()
    lines = [
        "| scene | fruits | picked (stopping / flowing) | stopping (s/fruit) | flowing (s/fruit) | saved "
        "| lower bound (s/fruit) | flowing / lower bound | min clearance (mm) | max v / vmax | max a / amax "
        "| straight stretch (mm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    med: dict[str, list[float]] = {k: [] for k in ("stop", "flow", "saved", "lb", "ratio")}
    for scene in scenes:
        planners = [CyclePlanner(profile, scene, cycle=CycleSettings(flow=f)) for f in (False, True)]
        stop, flow = (pl.plan_cycle(profile.home_rad) for pl in planners)
        if not flow.fruits or not stop.fruits:
            lines.append(f"| {scene.name} | {len(scene.fruits)} | {len(stop.fruits)} / {len(flow.fruits)} | - | - |")
            continue
        n = len(flow.fruits)
        row = (
            stop.seconds_per_fruit,
            flow.seconds_per_fruit,
            100.0 * (1 - flow.seconds_per_fruit / stop.seconds_per_fruit),
            flow.lower_bound_s / n,
            flow.cycle_time_s / flow.lower_bound_s,
        )
        for k, v in zip(med, row, strict=True):
            med[k].append(v)
        clear, v, a, dev = _checked(planners[1], flow, scene)
        lines.append(
            f"| {scene.name} | {len(scene.fruits)} | {len(stop.fruits)} / {n} | {row[0]:.2f} | {row[1]:.2f} "
            f"| {row[2]:.0f}% | {row[3]:.2f} | {row[4]:.3f} | {clear * 1000:.1f} | {v:.4f} | {a:.4f} "
            f"| {dev * 1000:.2f} |"
        )
        print(f"  planned {scene.name}: {row[0]:.2f} -> {row[1]:.2f} s/fruit, {row[4]:.3f}x its bound", file=sys.stderr)
    if med["flow"]:
        m = {k: statistics.median(v) for k, v in med.items()}
        lines.append(
            f"| **median** | | | {m['stop']:.2f} | {m['flow']:.2f} | {m['saved']:.0f}% | {m['lb']:.2f} "
            f"| {m['ratio']:.3f} | | | | |"
        )
    return "\n".join(lines)


def table(rows: list[tuple[str, dict]]) -> str:
    lines = [
        "| scene | cycle | fruits | picked | skipped | computed (s/fruit) | measured (s/fruit) | diff | wall (s/fruit) "
        "| exposed planning | exposed upload | fruits/hour (wall) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    med: dict[str, list[float]] = {k: [] for k in ("computed", "measured", "wall", "diff", "plan", "upload", "fph")}
    for name, c in rows:
        n = c["picked"]
        state = c["state"] if c["state"] == "done" else f"{c['state']}: {c['reason']}"
        if not n:
            lines.append(
                f"| {name} | {state} | {c['fruits_in_scene']} | 0 | {len(c['skipped'])} | - | - | - | - | - | - | - |"
            )
            continue
        comp, meas = c["computed_s"] / n, c["measured_s"] / n
        wall = c["wall_seconds_per_fruit"]
        total = wall * n
        diff = 100.0 * (meas / comp - 1)
        plan, upload = 100.0 * c["exposed_planning_s"] / total, 100.0 * c["exposed_upload_s"] / total
        for k, v in zip(med, (comp, meas, wall, diff, plan, upload, 3600.0 / wall), strict=True):
            med[k].append(v)
        lines.append(
            f"| {name} | {state} | {c['fruits_in_scene']} | {n} | {len(c['skipped'])} | {comp:.2f} | {meas:.2f} "
            f"| {diff:+.1f}% | {wall:.2f} | {plan:.2f}% | {upload:.2f}% | {3600.0 / wall:.0f} |"
        )
    if med["wall"]:
        m = {k: statistics.median(v) for k, v in med.items()}
        lines.append(
            f"| **median** | | | | | {m['computed']:.2f} | {m['measured']:.2f} | {m['diff']:+.1f}% | {m['wall']:.2f} "
            f"| {m['plan']:.2f}% | {m['upload']:.2f}% | {m['fph']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20, help="generated plant scenes (seeds 0..N-1)")
    ap.add_argument("--program-scenes", type=int, default=5, help="of them, also run in program mode at 9600 baud")
    ap.add_argument("--planned-only", action="store_true", help="the planned comparison alone (no pickd)")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    scenes = [default_scene()] + [plant_scene(s) for s in range(args.scenes)]
    from bench.docs import publish

    publish(
        "cycle-planned",
        f"python -m bench.cycle --scenes {args.scenes} --planned-only --write-docs",
        planned_table(scenes),
        args.write_docs,
    )
    if args.planned_only:
        return
    sections = []
    for backend, subset in (("sim", scenes), ("program", scenes[: args.program_scenes + 1])):
        rows = []
        for scene in subset:
            work = Path(tempfile.mkdtemp(prefix="bench-cycle-"))
            cyc = run_scene(scene, backend, work)
            if cyc["state"] == "done":
                shutil.rmtree(work, ignore_errors=True)
            else:  # keep pickd's log and the records of a cycle that did not complete
                print(f"  {backend} {scene.name}: {cyc['state']}: {cyc['reason']} (kept {work})", file=sys.stderr)
            rows.append((scene.name, cyc))
            measured, wall = cyc.get("seconds_per_fruit") or 0.0, cyc.get("wall_seconds_per_fruit") or 0.0
            print(
                f"  {backend} {scene.name}: {cyc['state']} {cyc['picked']}/{cyc['fruits_in_scene']} picked, "
                f"{measured:.2f} s/fruit measured, {wall:.2f} wall",
                file=sys.stderr,
            )
        title = "sim backend (pickd, simulated MK2 process)" if backend == "sim" else "program mode, 9600 baud, pty"
        sections.append(f"#### {title}\n\n{table(rows)}\n")

    publish(
        "cycle",
        f"python -m bench.cycle --scenes {args.scenes} --program-scenes {args.program_scenes} --write-docs",
        "\n".join(sections),
        args.write_docs,
        footer=(
            "\nMeasured: the arm's motions start to arrival plus their stop until at rest, and the gripper's "
            "own times (program mode: the controller's stamps in its poll answers). Wall: from the cycle's "
            "start to its end, divided by the fruits picked: everything the arm waited for included. "
            "Exposed planning and upload are shares of the wall clock.\n"
        ),
    )


if __name__ == "__main__":
    main()
