"""The in-process simulated MK2 (mk2spec's drive model) behind the HAL interface, for tests.

The model keeps its own clock: each read or write first advances the physics (at its own fixed
rate) to the caller's time, so it runs against whatever clock drives the loop: a simulated clock
in the tests that run faster than real time. pickd runs the same model as a process of its own
instead (hal.sim.fieldbus, firmware_sim.fieldbus), so its physics is no part of the tick.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from hal.base import Hardware, HardwareError, JointCommand, JointState
from hal.end_effector import EndEffector, GripperState
from hal.parts import SetpointSink
from mk2spec.model import Injection, Mk2Model, SimParams


def sim_params(settings: dict) -> SimParams:
    """The `[hal.sim]` settings (initial_deg aside) as SimParams; an unknown key or a bad value is a
    ValueError naming it."""
    known = {f.name for f in fields(SimParams)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"hal.sim: unknown setting(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    return SimParams(**settings)


class ModelGripper(EndEffector):
    """The model's gripper (mk2spec.gripper), on the model's clock."""

    def __init__(self, hal: SimHardware):
        self._hal = hal

    def open(self) -> None:
        m = self._hal.model
        m.gripper.command(False, m.t)

    def close(self) -> None:
        m = self._hal.model
        m.gripper.command(True, m.t)

    def read(self) -> GripperState:
        g = self._hal.model.gripper
        self.fault_reason = g.fault
        return GripperState(g.state)


class SimHardware(Hardware):
    backend = "sim"
    # the model buffers the look-ahead rows (mk2spec.row_buffer), as the fieldbus's controller does
    setpoint_sink = SetpointSink(span_s=2.0)

    def __init__(self, profile, initial_deg=None, **params):
        super().__init__(profile)
        self.params = sim_params(params)
        self.initial_rad = None if initial_deg is None else np.radians(np.asarray(initial_deg, dtype=float))
        self.model: Mk2Model | None = None
        self._t0_ns: int | None = None
        self.end_effector = ModelGripper(self)

    @property
    def inject(self) -> Injection:
        """Fault injection (tests): blocked joints, added load, dead encoders."""
        return self.model.inject

    def _model_time(self, now_ns: int) -> float:
        if self._t0_ns is None:
            self._t0_ns = now_ns
        return (now_ns - self._t0_ns) * 1e-9

    def _on_configure(self) -> None:
        self.model = Mk2Model(self.profile, self.params, self.initial_rad)

    def _on_activate(self) -> None:
        self.model.servo_on = True

    def _on_deactivate(self) -> None:
        pass

    def _on_read(self, now_ns: int) -> JointState:
        m = self.model
        m.advance_to(self._model_time(now_ns))
        s = m.state()
        return JointState(now_ns, s.t_s, s.position_rad, s.velocity_rad_s, s.counts, s.in_position, s.moving, s.faults)

    def _on_write(self, cmd: JointCommand) -> None:
        m = self.model
        t = self._model_time(cmd.stamp_ns)
        m.advance_to(t)
        if not m.set_setpoint(
            cmd.position_rad,
            cmd.velocity_rad_s,
            cmd.acceleration_rad_s2,
            stamp_s=t,
            ahead=cmd.ahead,
            ahead_step_s=cmd.ahead_step_ns * 1e-9,
        ):
            raise HardwareError(f"sim: controller in protective stop ({', '.join(m.faults) or 'stopped'})")

    def _on_error(self, reason: str) -> None:
        # Hold: the controller decelerates its reference to rest on its own.
        if self.model is not None and not self.model.protective_stop:
            self.model.start_protective_stop("HOST_ERROR")

    def _on_recover(self) -> bool:
        return self.model.reset()
