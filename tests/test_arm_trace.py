"""The simulated arm's own trace (firmware_sim/trace.py): every physics step's links on the
machine's monotonic clock, cut by time, as bench/stall.py reads it."""

from __future__ import annotations

import numpy as np

from firmware_sim.trace import BLOCK_ROWS, ArmTrace, read_trace
from mk2spec.model import Mk2Model


def test_every_step_is_a_row_on_the_monotonic_clock_and_a_window_cuts_them(tmp_path, profile):
    path = tmp_path / "arm.f64"
    origin = {"s": None}
    model = Mk2Model(profile)
    model.trace = ArmTrace(str(path), profile.dof, lambda: origin["s"])
    model.advance_to(0.010)  # before the owner's clock starts: nothing written
    origin["s"] = 1000.0
    model.set_setpoint(model.theta + np.radians([5, 0, 0, 0, 0]))
    model.advance_to(0.010 + 0.2)
    model.trace.close()
    model.advance_to(0.3)  # after close: ignored, no error
    rows = read_trace(str(path), profile.dof)
    assert len(rows) == 200 and len(rows) % BLOCK_ROWS == 0
    assert np.allclose(np.diff(rows[:, 0]), model.dt)
    assert abs(rows[0, 0] - 1000.011) < 1e-9  # the first step after the origin, at its own time
    assert np.all(np.diff(rows[:, 1]) >= 0) and rows[-1, 1] - rows[0, 1] > np.radians(1)  # joint 1 moved
    assert np.allclose(rows[:, 2:], rows[0, 2:])  # the others held
    window = read_trace(str(path), profile.dof, 1000.0495, 1000.1005)
    assert len(window) == 51 and abs(window[0, 0] - 1000.05) < 1e-9 and abs(window[-1, 0] - 1000.1) < 1e-9
