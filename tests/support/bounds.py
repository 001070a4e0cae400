"""The joint bounds checked on a record: every setpoint the tick sent, at the loop rate."""

from __future__ import annotations

import numpy as np

from daemon.runtime.record import iter_topic
from mk2spec.robot import default_profile

SLACK = 1.02  # the limit guard's own rounding between samples of a bound-hitting profile


def assert_setpoints_within_bounds(records, velocity_scale: float = 1.0, after_ns: int = 0) -> int:
    """Every recorded setpoint (after `after_ns`) within the profile's velocity bounds times
    `velocity_scale` and its acceleration bounds times its square; the number checked."""
    p = default_profile()
    vmax = np.degrees(p.velocity_max_rad_s) * velocity_scale * SLACK
    amax = np.degrees(p.acceleration_max_rad_s2) * velocity_scale**2 * SLACK
    sps = [s for s in iter_topic(records, "/setpoints") if s["t_ns"] >= after_ns]
    v = np.abs([s["velocity_deg_s"] for s in sps])
    a = np.abs([s["acceleration_deg_s2"] for s in sps])
    over_v, over_a = np.argwhere(v > vmax), np.argwhere(a > amax)
    assert not len(over_v), f"setpoint {over_v[0][0]} joint {over_v[0][1] + 1}: {v[tuple(over_v[0])]:.2f} deg/s"
    assert not len(over_a), f"setpoint {over_a[0][0]} joint {over_a[0][1] + 1}: {a[tuple(over_a[0])]:.2f} deg/s2"
    return len(sps)
