"""An operator's stop mid-motion on the buffered backends (the MK2 stream over a pty, CAN in
interpolated position mode over SLCAN): the arm at rest on its path, the run `stopped`, no fault
to reset. Known to fail (docs/reliability.md, "Known limits", the first): the drive's buffer runs
dry under the executor's stop and the drive latches UNDERRUN. Marked xfail, strict: the day the
stop lives in the drive, these pass and the mark must go."""

from __future__ import annotations

import time

import pytest

from tests.support.processes import pickd_on, wait_status
from tests.test_scene_update import GOAL_DEG

pytestmark = pytest.mark.hil


@pytest.mark.xfail(
    strict=True, raises=AssertionError, reason="a stop on a buffered drive ends in UNDERRUN (docs/reliability.md)"
)
@pytest.mark.parametrize("backend", ["mk2-stream", pytest.param("canopen", marks=pytest.mark.can)])
def test_a_stop_mid_motion_on_a_buffered_drive_ends_stopped_without_a_fault(tmp_path, backend):
    with pickd_on(tmp_path, backend) as (d, c):
        plan = c.call("execute", to_deg=GOAL_DEG, motion="stops")
        time.sleep(0.35)
        c.call("stop")
        st = wait_status(c, lambda s: (s.get("last_result") or {}).get("plan_id") == plan["plan_id"])
        assert st["last_result"]["outcome"] == "stopped", st["last_result"]
        assert st["state"] == "IDLE", st.get("fault")
