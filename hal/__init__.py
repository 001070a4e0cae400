"""Hardware abstraction layer: one lifecycle interface, backends chosen by name (like python-can).

hw = open_hardware("sim", profile, {"rate_hz": 1000})
hw.configure(); hw.activate()
hw.write(JointCommand(...)); state = hw.read(now_ns)
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from hal.base import (
    Hardware,
    HardwareError,
    JointCommand,
    JointState,
    Lifecycle,
    LifecycleError,
    LimitGuard,
    LimitViolation,
    ProgramProgress,
)
from hal.end_effector import COMPLETES, EndEffector, GripperState
from hal.parts import SetpointSink, TrajectoryQueue

# Backend name -> "module:class". Imported on demand, so a backend's own dependencies (pyserial,
# python-can) are only needed when it is used.
BACKENDS = {
    "sim": "hal.sim:SimHardware",  # pickd runs it in a process of its own instead (hal.sim.fieldbus)
    "mk2": "hal.mk2.backend:open_mk2",  # hal.mk2.mode: "stream" or "program"
    "canopen": "hal.canopen:CanopenHardware",  # CiA 402 drives and the gripper on a CAN bus
}


# Backends pickd opens on its own behalf, never named in a configuration.
INTERNAL_BACKENDS = {
    "sim-fieldbus": "hal.sim.fieldbus:SimFieldbusHardware",  # the real-time process's end of the simulated MK2
}


def open_hardware(backend: str, profile, settings: dict[str, Any] | None = None) -> Hardware:
    """Instantiate the backend named in the configuration (unconfigured)."""
    if backend in INTERNAL_BACKENDS:
        module, cls = INTERNAL_BACKENDS[backend].split(":")
        return getattr(import_module(module), cls)(profile, **(settings or {}))
    if backend not in BACKENDS:
        raise ValueError(f"hal.backend: unknown backend {backend!r} (known: {', '.join(sorted(BACKENDS))})")
    module, cls = BACKENDS[backend].split(":")
    return getattr(import_module(module), cls)(profile, **(settings or {}))


__all__ = [
    "BACKENDS",
    "COMPLETES",
    "EndEffector",
    "GripperState",
    "Hardware",
    "HardwareError",
    "JointCommand",
    "JointState",
    "Lifecycle",
    "LifecycleError",
    "LimitGuard",
    "LimitViolation",
    "ProgramProgress",
    "SetpointSink",
    "TrajectoryQueue",
    "open_hardware",
]
