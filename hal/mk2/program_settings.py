"""Program mode's settings (`[hal.mk2]` with `mode = "program"`): their defaults where a reason
goes with them, and their bounds, checked once at start."""

from __future__ import annotations

from mk2spec import protocol as wire

# The controller's host watchdog (`HOSTWD`): a host stall rides through up to it less the
# keep-alive's gap (a line at least every 0.2 s, ProgramWorker.maybe_poll): ~0.7 s at 1.0 s. A host
# that died leaves the arm on its certified, queued motion 1 s at most before the controller stops
# it (docs/mk2-protocol.md, "Host watchdog").
HOST_WATCHDOG_S = 1.0


def check_settings(
    point_interval_s: float,
    max_point_interval_s: float,
    point_tolerance_deg: float,
    stream_lead_s: float,
    host_watchdog_s: float,
) -> None:
    """ValueError naming the setting, its value and its range."""
    if not point_interval_s > 0:
        raise ValueError(f"hal.mk2.point_interval_s: expected > 0 s, got {point_interval_s}")
    if not point_interval_s <= max_point_interval_s <= 1.0:
        raise ValueError(
            f"hal.mk2.max_point_interval_s: expected {point_interval_s} (point_interval_s) to 1.0 s, "
            f"got {max_point_interval_s}"
        )
    if not 0 < point_tolerance_deg <= 1.0:
        raise ValueError(f"hal.mk2.point_tolerance_deg: expected (0, 1] deg, got {point_tolerance_deg}")
    if not 0.05 <= stream_lead_s <= 2.0:
        raise ValueError(f"hal.mk2.stream_lead_s: expected 0.05 to 2.0 s, got {stream_lead_s}")
    lo_ms, hi_ms = wire.HOST_WATCHDOG_MS
    if not lo_ms / 1000 <= host_watchdog_s <= hi_ms / 1000:
        raise ValueError(f"hal.mk2.host_watchdog_s: expected {lo_ms / 1000} to {hi_ms / 1000} s, got {host_watchdog_s}")
