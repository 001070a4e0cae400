"""pickd on the CANopen backend against the simulated drives behind a simulated SLCAN adapter
(`python -m firmware_sim --can-slcan`, a real pseudo-terminal, python-can's slcan interface,
1 Mbit/s paced, 250 Hz SYNC)."""

from __future__ import annotations

import contextlib
import json
import subprocess
import time

import numpy as np
import pytest

from tests.support.cycle_time import check_cycle_time
from tests.support.hogs import cpu_hogs
from tests.support.processes import BIN, DaemonProcess, FirmwareProcess, point_link, wait_status
from tests.support.settle import settled

pytestmark = [pytest.mark.hil, pytest.mark.can]


class CanFirmware(FirmwareProcess):
    def __init__(self, *flags):
        super().__init__("--can-slcan", "SLCAN", *flags)


def _config(device, extra: str = "") -> str:
    # The shipped defaults: the drives run interpolated position mode (their buffer holds the
    # future, so a late tick of this loaded machine does not reach them), the TPDO timeout and the
    # heartbeat consumer time are the cart's.
    return f'[hal]\nbackend = "canopen"\n[hal.canopen]\ninterface = "slcan"\nchannel = "{device}"\n{extra}'


@contextlib.contextmanager
def _pickd_on_can(tmp_path, fw_flags=(), extra: str = ""):
    fw = CanFirmware(*fw_flags)
    try:
        d = DaemonProcess(tmp_path, config=_config(fw.device, extra))
        try:
            yield fw, d
        finally:
            d.stop()
    finally:
        fw.stop()


def test_the_default_pick_over_slcan_takes_its_computed_time(tmp_path):
    with _pickd_on_can(tmp_path) as (fw, d):
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
        result = json.loads(r.stdout)
        with d.client() as c:
            st = c.call("status")
    assert result["outcome"] == "done" and settled(result["final_error_counts"]), result
    assert abs(result["measured_s"] / result["computed_s"] - 1) <= 0.03, result
    link = st["hal"]["link"]
    assert st["hal"]["backend"] == "canopen" and link["bus_load"] == pytest.approx(0.374, abs=0.001)
    assert link["tpdos"] > 0.9 * 5 * link["syncs"] > 500  # five axes answer every SYNC
    assert link.get("emcy", 0) == 0 and link.get("timeouts", 0) == 0


@pytest.mark.long
def test_the_pick_cycle_over_slcan_with_the_gripper_node_and_cpu_hogs(tmp_path):
    """Every default fruit picked through the CANopen gripper (node 6), two CPU hogs beside it."""
    with cpu_hogs(2, seconds=300), _pickd_on_can(tmp_path) as (fw, d):
        r = d.pickctl("pick", "--all", "--json", timeout=240)
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-3000:] + fw.stderr_text()[-2000:]
        cycle = json.loads(r.stdout)
    assert cycle["state"] == "done" and cycle["picked"] == 3, cycle
    assert check_cycle_time(cycle) is None, (check_cycle_time(cycle), cycle)
    assert all(f["outcome"] == "picked" for f in cycle["fruits"])


@pytest.mark.parametrize(
    "fault, reason",
    [
        ("emcy:3@0.3", "EMCY from node 3 (joint 3): 0x2310 continuous over-current"),
        ("heartbeat:2@0.3+1.5", "node 2 (joint 2)"),
        ("bus-off@0.3+0.8", "bus silent"),
    ],
)
def test_a_can_fault_mid_move_ends_at_rest_in_fault_with_a_readable_record(tmp_path, fault, reason):
    with _pickd_on_can(tmp_path, ("--can-fault", fault)) as (fw, d):
        r = d.pickctl("execute", "--to", "100,-60,60,90,0", "--json")
        assert r.returncode != 0
        result = json.loads(r.stdout)
        assert result["outcome"] == "fault" and reason in result["fault"], result
        with d.client() as c:
            st = wait_status(c, lambda s: s["state"] == "FAULT", 10.0)
            assert reason in st["fault"]
            time.sleep(0.5)  # the quick stop takes at most ~0.4 s from full speed
            first = np.array(c.call("status")["position_deg"])
            time.sleep(0.3)
            assert np.max(np.abs(np.array(c.call("status")["position_deg"]) - first)) < 0.01  # at rest
            assert np.max(np.abs(first - [0, -90, 90, 90, 0])) > 5  # it had moved ...
            assert np.max(np.abs(first - [100, -60, 60, 90, 0])) > 5  # ... and stopped short
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"  # nothing before reset
            deadline = time.monotonic() + 20  # a silent node or the bus comes back; then the reset holds
            while (reply := c.request("reset"))["ok"] is not True:
                assert time.monotonic() < deadline, reply
                assert reply["error"]["code"] == "reset_refused", reply
                time.sleep(0.3)
        summary = subprocess.run(
            [str(BIN / "pickctl"), "log", "summary", result["record"]], capture_output=True, text=True
        )
        assert summary.returncode == 0 and "fault" in summary.stdout, summary.stdout + summary.stderr
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0 and json.loads(r.stdout)["outcome"] == "done", r.stdout + r.stderr


@pytest.mark.long
def test_the_adapter_vanishing_mid_move_then_coming_back(tmp_path):
    """The simulated adapter's process exits mid-move (a USB plug pulled): FAULT, the bus is reopened
    with back-off on the same device name once it is back, motion only after the reset."""
    link = tmp_path / "ttyCAN"  # a stable name, as udev's /dev/serial/by-id gives
    fw = CanFirmware("--exit-after", "0.3")
    point_link(link, fw.device)
    d = DaemonProcess(tmp_path, config=_config(link, "reconnect_max_s = 0.5\n"))
    fw2 = None
    try:
        r = d.pickctl("execute", "--to", "100,-60,60,90,0", "--json")
        assert r.stdout, r.stderr
        result = json.loads(r.stdout)
        assert result["outcome"] == "fault", result
        assert any(s in result["fault"] for s in ("link lost", "bus silent")), result["fault"]
        point_link(link, None)  # the adapter gone: its name with it (this test runs alone, so no
        # other pty can take the freed number before)
        with d.client() as c:
            fw2 = CanFirmware()
            point_link(link, fw2.device)
            deadline = time.monotonic() + 20
            while (reply := c.request("reset"))["ok"] is not True:
                assert time.monotonic() < deadline, reply
                time.sleep(0.3)
            st = c.call("status")
            assert st["state"] == "IDLE" and st["hal"]["link"].get("reconnects", 0) >= 1, st
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0 and json.loads(r.stdout)["outcome"] == "done", r.stdout + r.stderr
    finally:
        d.stop()
        fw.stop()
        if fw2 is not None:
            fw2.stop()
