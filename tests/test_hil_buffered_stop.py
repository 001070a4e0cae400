"""An operator's stop mid-motion on the buffered backends (the MK2 stream over a pty, CAN in
interpolated position mode over SLCAN): the drive brakes along the rows it holds (the stream's H
frame, CiA 402's halt bit with 0x605D = HALT_ON_PATH), the arm comes to rest on its path, the run
is `stopped` with no fault to reset, and the next motion runs from where the arm stopped. (Before
the halt lived in the drive, the executor's stop rows ran the drive's buffer dry: UNDERRUN.)"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.support.processes import pickd_on, wait_status
from tests.test_scene_update import GOAL_DEG

pytestmark = pytest.mark.hil

ON_PATH_DEG = 0.05  # the arrival band: a stop on the line is within it of the line


def _off_line_deg(q, a, b) -> tuple[float, float]:
    """The distance (deg, largest joint) of q from the line a-b, and where along it q lies (0..1)."""
    q, a, b = (np.asarray(v, dtype=float) for v in (q, a, b))
    d = b - a
    s = float((q - a) @ d / (d @ d))
    return float(np.abs(q - (a + s * d)).max()), s


@pytest.mark.parametrize("backend", ["mk2-stream", pytest.param("canopen", marks=pytest.mark.can)])
def test_a_stop_mid_motion_on_a_buffered_drive_ends_stopped_on_the_path_and_the_arm_moves_on(tmp_path, backend):
    with pickd_on(tmp_path, backend) as (d, c):
        plan = c.call("execute", to_deg=GOAL_DEG, motion="stops")
        time.sleep(0.35)  # on the first line, at speed (it takes ~1 s)
        c.call("stop")
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        assert st["last_result"]["outcome"] == "stopped", st["last_result"]
        assert st["state"] == "IDLE", st.get("fault")
        assert st["hal"]["link"]["halts"] == 1, st["hal"]["link"]
        off_deg, along = _off_line_deg(st["position_deg"], plan["start_deg"], plan["waypoints_deg"][1])
        assert off_deg < ON_PATH_DEG and 0.05 < along < 0.95, (off_deg, along, st["position_deg"])
        # The drive holds where it stopped and takes the next motion, planned from there.
        home = c.call("execute", to_deg=plan["start_deg"], motion="stops")
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == home["plan_id"])
        assert st["last_result"]["outcome"] == "done", st["last_result"]
        assert np.abs(np.subtract(st["position_deg"], plan["start_deg"])).max() < ON_PATH_DEG
