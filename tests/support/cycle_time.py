"""The pick cycle's time against its plan, as the HIL tests judge it."""

from __future__ import annotations


def check_cycle_time(cycle: dict, tolerance: float = 0.03) -> str | None:
    """None when the cycle took its computed time within `tolerance`, or less by no more than its
    stops: every motion's end and via point is planned at the profile's settle (the paper's 0.2 s),
    and a drive that holds the future in its buffer arrives with less lag and may come to rest
    sooner; the motions themselves are never faster than timed. Else what was wrong."""
    stops_s = sum(s["stops"] * s["planned_stop_s"] for f in cycle["fruits"] for s in f["steps"] if "stops" in s)
    measured, computed = cycle["measured_s"], cycle["computed_s"]
    if measured > (1 + tolerance) * computed:
        return f"the cycle took {measured:.3f} s, over {100 * tolerance:.0f}% more than its computed {computed:.3f} s"
    if measured < (1 - tolerance) * (computed - stops_s):
        return (
            f"the cycle took {measured:.3f} s, less than its computed {computed:.3f} s without its stops "
            f"({stops_s:.2f} s): faster than timed"
        )
    return None
