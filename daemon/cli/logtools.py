"""`pickctl log summary` and `pickctl log plot`: read MCAP records (complete or cut off)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from daemon.runtime.record import iter_topic, read_records


def summarize(path: str | Path) -> dict[str, Any]:
    records, complete = read_records(path)
    counts = Counter(r.topic for r in records)
    stamps = [r.log_time_ns for r in records]
    events = list(iter_topic(records, "/events"))
    faults = [e.get("reason", "") for e in events if e.get("event") == "fault"]
    result = next((e for e in events if e.get("event") == "motion_end"), None)
    plan = next(iter_topic(records, "/plan"), None)
    return {
        "file": str(path),
        "complete": complete,
        "channels": dict(sorted(counts.items())),
        "messages": len(records),
        "duration_s": (max(stamps) - min(stamps)) * 1e-9 if stamps else 0.0,
        "faults": faults,
        "plan_id": plan.get("plan_id") if plan else None,
        # the motion's own figure where it ended (a speed change or a new goal timed its rest again)
        "computed_s": result.get("computed_s") if result else plan.get("motion_time_s") if plan else None,
        "motion": plan.get("motion", "stops") if plan else None,  # records before smooth motions: stops
        "measured_s": result.get("measured_s") if result else None,
        "outcome": result.get("outcome") if result else None,
        # the operator's hand (docs/execution.md): pauses, speed changes and new goals, in order
        "operator": [_operator_line(e) for e in events if e.get("event") in OPERATOR_EVENTS],
    }


OPERATOR_EVENTS = ("pause", "paused", "resume", "retimed", "replaced")


def _operator_line(e: dict) -> str:
    if e["event"] == "retimed":
        return f"speed {e['override']:g}: the rest timed again, {e['rest_computed_s']:.3f} s from the hand-over"
    if e["event"] == "replaced":
        return f"a new goal {e['goal_deg']} deg, {e['rest_computed_s']:.3f} s from the hand-over"
    if e["event"] == "pause":
        return f"pause: braking computed {e.get('braking_s')} s"
    if e["event"] == "paused":
        return f"paused at {e.get('at_deg')} deg"
    return f"resumed: the rest computed {e.get('computed_s')} s"


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"{s['file']}: {'complete' if s['complete'] else 'CUT OFF (read up to the cut)'}",
        f"  duration {s['duration_s']:.3f} s, {s['messages']} messages",
    ]
    for topic, n in s["channels"].items():
        lines.append(f"  {topic:14s} {n}")
    if s["plan_id"]:
        measured = f"{s['measured_s']:.3f} s" if s["measured_s"] is not None else "-"
        lines.append(
            f"  plan {s['plan_id']} ({s['motion']}): computed {s['computed_s']:.3f} s, measured {measured}, "
            f"outcome {s['outcome'] or 'unfinished'}"
        )
    lines.extend(f"  {line}" for line in s["operator"])
    lines.append("  faults: " + ("; ".join(s["faults"]) if s["faults"] else "none"))
    return "\n".join(lines)


def plot(path: str | Path, output: str | Path) -> Path:
    """Measured (lines) and computed (dots) joint angles and velocities, like the paper's Figs. 4-5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records, complete = read_records(path)
    sp = list(iter_topic(records, "/setpoints"))
    st = list(iter_topic(records, "/joint_states"))
    if not sp or not st:
        raise ValueError(f"{path}: no /setpoints or /joint_states messages to plot")
    t0 = sp[0]["t_ns"]
    ts = (np.array([m["t_ns"] for m in sp]) - t0) * 1e-9
    tm = (np.array([m["t_ns"] for m in st]) - t0) * 1e-9
    q_sp, v_sp = np.array([m["position_deg"] for m in sp]), np.array([m["velocity_deg_s"] for m in sp])
    q_m, v_m = np.array([m["position_deg"] for m in st]), np.array([m["velocity_deg_s"] for m in st])
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    step = max(1, len(ts) // 120)
    for j in range(q_sp.shape[1]):
        c = colors[j % len(colors)]
        axes[0].plot(tm, q_m[:, j], color=c, label=f"joint {j + 1}")
        axes[0].plot(ts[::step], q_sp[::step, j], ".", color=c, markersize=3)
        axes[1].plot(tm, v_m[:, j], color=c)
        axes[1].plot(ts[::step], v_sp[::step, j], ".", color=c, markersize=3)
    axes[0].set_ylabel("joint angle (deg)")
    axes[1].set_ylabel("joint velocity (deg/s)")
    axes[1].set_xlabel("time (s)")
    for e in iter_topic(records, "/events"):  # where the operator's hand changed the timing
        if e.get("event") in ("pause", "retimed", "replaced") and e.get("at_ns"):
            for ax in axes:
                ax.axvline((e["at_ns"] - t0) * 1e-9, color="0.5", linestyle="--", linewidth=0.8)
            label = {"pause": "pause", "retimed": f"speed {e.get('override', '')}", "replaced": "new goal"}[e["event"]]
            axes[0].annotate(label, ((e["at_ns"] - t0) * 1e-9, 1.0), xycoords=("data", "axes fraction"), fontsize=7)
    axes[0].legend(loc="best", fontsize=8)
    plan = next(iter_topic(records, "/plan"), None)
    kind = f", {plan.get('motion', 'stops')} motion" if plan else ""
    title = f"{Path(path).name}{kind}: measured (-) and computed (.)" + ("" if complete else " [file cut off]")
    axes[0].set_title(title)
    fig.tight_layout()
    out = Path(output)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
