"""A stall of pickd's real-time process within the span never reaches the arm, on the backends whose
controller holds the future (issue #29): the simulated firmware as a real process, pickd's real-time
process SIGSTOPped 150 ms in the middle of a motion. bench/stall.py measures the same for every
duration, 20 times each (docs/benchmarks.md)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.support.processes import DaemonProcess, FirmwareProcess

pytestmark = pytest.mark.hil

CONFIGS = {
    "mk2-stream": (
        "--pty",
        "PTY",
        '[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{dev}"\nbaud = 115200\n[loop]\nrate_hz = 200\n',
    ),
    "canopen": (
        "--can-slcan",
        "SLCAN",
        '[hal]\nbackend = "canopen"\n[hal.canopen]\ninterface = "slcan"\nchannel = "{dev}"\n',
    ),
}


def _wait(c, done, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not done(st := c.call("status")):
        assert time.monotonic() < deadline, st
        time.sleep(0.02)
    return st


@pytest.mark.parametrize("backend", sorted(CONFIGS))
def test_a_stall_within_the_span_leaves_the_motion_done_on_its_computed_time(tmp_path, backend):
    transport, kind, config = CONFIGS[backend]
    fw = FirmwareProcess(transport, kind)
    try:
        d = DaemonProcess(tmp_path, config=config.format(dev=fw.device))
        try:
            with d.client() as c:
                _wait(c, lambda s: s["state"] == "IDLE")
                assert c.call("status")["loop"]["span_s"] == 0.2  # the shipped default
                plan = c.call("execute", to_fruit="tomato-1")
                time.sleep(0.4 * plan["motion_time_s"])  # mid-motion, at speed
                os.kill(d.rt_pid(), signal.SIGSTOP)
                time.sleep(0.15)
                os.kill(d.rt_pid(), signal.SIGCONT)
                st = _wait(c, lambda s: s["state"] in ("IDLE", "FAULT"))
                result = st["last_result"]
                assert st["state"] == "IDLE" and result["outcome"] == "done", (st.get("fault"), result)
                assert max(result["final_error_counts"]) <= 2, result
                # the arm did not pause: the motion took its time, but where the stall hid its arrival
                assert result["measured_s"] <= result["computed_s"] * 1.03 + 0.15, result
                assert st["hal"]["link"]["buffer_fill_s"] > 0  # the controller holds the goal at rest
        finally:
            d.stop()
    finally:
        fw.stop()
