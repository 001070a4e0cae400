"""The supervisor's status, as the control API's `status` answers it (docs/control-api.md)."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from daemon.runtime.supervisor import Supervisor


def deg(q) -> list[float]:
    """Joint values in rad as degrees, rounded for people (4 decimals)."""
    return [round(math.degrees(float(v)), 4) for v in q]


def arm_status(sup: Supervisor) -> dict[str, Any]:
    """The state, the scene, the HAL, the arm and the motion: read under the supervisor's lock."""
    st, sp = sup.last_state, sup.last_setpoint
    out: dict[str, Any] = {
        "state": sup.visible_state.value,
        "fault": sup.fault_reason,
        "scene": {
            "name": sup.scene.name,
            "version": sup.scene_version,
            "fruits": [f.name for f in sup.scene.fruits],
        },
        "hal": {
            "backend": sup.hal_status["backend"],
            "lifecycle": sup.hal_status["lifecycle"],
            "error": sup.hal_status["error"],
            **({"link": sup.hal_status["link"]} if sup.hal_status.get("link") is not None else {}),
        },
        "at_rest": sup.at_rest,
        "plans": sup.plans.newest(10),
        "speed_override": sup.speed_override,
    }
    if sup.paused is not None:
        out["paused"] = sup.paused.to_dict()
    elif sup.pausing is not None:
        out["pausing"] = {"braking_computed_s": sup.pausing.braking_s}
    if st is not None:
        out["position_deg"] = deg(st.position_rad)
        out["velocity_deg_s"] = deg(st.velocity_rad_s)
        out["in_position"] = st.in_position
        out["controller_faults"] = list(st.faults)
    if sup.hold_rad is not None:
        out["setpoint_deg"] = deg(sup.hold_rad if sp is None else sp.position_rad)
    run = sup.run
    if run is not None:
        traj = run.plan.plan.trajectory
        out["motion"] = {
            "plan_id": run.plan.plan_id,
            "segment": run.segment + 1,
            "segments": len(traj.segments),
            "phase": run.phase.value,
            "elapsed_s": (time.monotonic_ns() - run.start_ns) * 1e-9,
            "computed_s": traj.motion_time_s,
        }
    if sup.last_result is not None:
        out["last_result"] = sup.last_result.to_dict()
    if sup.gripper_state is not None:
        out["gripper"] = sup.gripper_state
    return out


def with_cycle_and_loop(sup: Supervisor, out: dict[str, Any]) -> dict[str, Any]:
    """The cycle's progress and the real-time loop's figures (each takes its own locks)."""
    cycle = sup.cycle
    if cycle is not None:
        out["cycle"] = cycle.progress()
    if sup.rt is not None:
        out["loop"] = _loop_status(sup)
    return out


def _loop_status(sup: Supervisor) -> dict[str, Any]:
    """The real-time process: where and how it runs, and its ticks' figures since it started."""
    s = sup.loop_figures()

    return {
        "rate_hz": sup.settings.rate_hz,
        "span_s": sup.settings.span_s,  # the host stall the drive's buffer rides through (streamed backends)
        # a motion from rest starts this long after it is accepted: the link fills the drive's buffer
        "start_lead_s": sup.rt_info.get("start_lead_s"),
        "scheduling": sup.rt_info.get("scheduling", "unknown"),
        "memory": sup.rt_info.get("memory", "unknown"),
        "cpu_latency": sup.rt_info.get("cpu_latency", "unknown"),  # /dev/cpu_dma_latency held at 0, or why not
        "pid": sup.rt_info.get("pid"),
        "cpus": sup.rt_info.get("cpus"),  # where the real-time process runs
        "ticks": s.ticks,
        "overruns": s.overruns,
        "missed_deadlines": s.missed_deadlines,
        "dropped_samples": s.dropped_samples,
        "lateness_p50_us": s.lateness_p50_us,
        "lateness_p99_us": s.lateness_p99_us,
        "lateness_max_us": round(s.lateness_max_us, 1),
        "work_p50_us": s.work_p50_us,
        "work_p99_us": s.work_p99_us,
        "work_max_us": round(s.work_max_us, 1),
    }
