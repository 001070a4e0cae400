"""pickd on the MK2 serial backend against the simulated firmware on a real pseudo-terminal
(stream mode). Program mode and the link benchmark are still to come (see the serial-link issue)."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.daemon_proc import DaemonProcess


class Firmware:
    def __init__(self, *flags):
        self.proc = subprocess.Popen([sys.executable, "-m", "firmware_sim", "--pty", *flags], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        kind, self.device = self.proc.stdout.readline().split()
        assert kind == "PTY" and self.device.startswith("/dev/")

    def stop(self):
        self.proc.kill()
        self.proc.wait()


# The simulated controller is a Python process sharing two cores with pytest, pickd and its
# planner; a real MK2 answers within milliseconds, so the cart keeps the 0.1 s default.
REPLY_TIMEOUT_S = 0.3


def _daemon(tmp_path, fw, rate_hz=200):
    config = (f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{fw.device}"\nbaud = 115200\n'
              f'reply_timeout_s = {REPLY_TIMEOUT_S}\n[loop]\nrate_hz = {rate_hz}\n')
    return DaemonProcess(tmp_path, config=config)


def test_a_pick_over_the_pty_in_stream_mode(tmp_path):
    fw = Firmware()
    d = _daemon(tmp_path, fw)
    try:
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr + d.log_path.read_text()[-2000:]
        result = json.loads(r.stdout)
        assert result["outcome"] == "done" and max(result["final_error_counts"]) <= 2
        with d.client() as c:
            st = c.call("status")
        link = st["hal"]["link"]
        assert st["hal"]["backend"] == "mk2" and link["states"] > 0.9 * link["frames_sent"] > 100
    finally:
        d.stop()
        fw.stop()


def test_corrupted_lines_are_rejected_counted_and_never_applied(tmp_path):
    fw = Firmware("--corrupt", "0.05", "--seed", "3")
    d = _daemon(tmp_path, fw)
    try:
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["outcome"] == "done"
        with d.client() as c:
            link = c.call("status")["hal"]["link"]
        assert link.get("bad_checksum", 0) + link.get("naks", 0) > 5
        assert any(e.get("event", "").startswith("link_") for e in d.log_events())
    finally:
        d.stop()
        fw.stop()


def test_the_firmware_dying_mid_move_faults_the_daemon(tmp_path):
    fw = Firmware()
    d = _daemon(tmp_path, fw)
    try:
        r = d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait")
        assert r.returncode == 0, r.stderr
        time.sleep(0.3)
        fw.stop()  # the controller process dies mid-move
        with d.client() as c:
            deadline = time.monotonic() + 10
            while (st := c.call("status"))["state"] != "FAULT" and time.monotonic() < deadline:
                time.sleep(0.05)
            assert st["state"] == "FAULT"
            assert "link lost" in st["fault"] or "no state frame from the controller" in st["fault"]
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"  # nothing moves before reset
    finally:
        d.stop()


@pytest.mark.parametrize("rate", [250])
def test_a_stream_rate_the_baud_cannot_carry_is_refused(tmp_path, rate):
    fw = Firmware()
    try:
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{fw.device}"\nbaud = 115200\n[loop]\nrate_hz = {rate}\n')
        r = subprocess.run([sys.executable, "-m", "daemon.pickd", "--config", str(cfg),
                            "--check-config"], capture_output=True, text=True)
        assert r.returncode == 2
        assert "hal.mk2.rate_hz: 250 Hz needs more than 115200 baud carries (219 Hz at most" in r.stderr
    finally:
        fw.stop()


def test_reconnect_when_the_controller_is_back_and_move_only_after_reset(tmp_path):
    link = tmp_path / "ttyMK2"  # a stable name for the port, as udev's /dev/serial/by-id gives
    fw = Firmware()
    link.symlink_to(fw.device)
    config = (f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{link}"\nbaud = 115200\nreconnect_max_s = 0.5\n'
              f'reply_timeout_s = {REPLY_TIMEOUT_S}\n[loop]\nrate_hz = 200\n')
    d = DaemonProcess(tmp_path, config=config)
    fw2 = None
    try:
        assert d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait").returncode == 0
        time.sleep(0.3)
        fw.stop()  # killed mid-move
        with d.client() as c:
            deadline = time.monotonic() + 10
            while c.call("status")["state"] != "FAULT" and time.monotonic() < deadline:
                time.sleep(0.05)
            fw2 = Firmware()  # the controller is back, on another pty
            link.unlink()
            link.symlink_to(fw2.device)
            deadline = time.monotonic() + 10
            while c.call("status")["hal"]["link"].get("reconnects", 0) < 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            st = c.call("status")
            assert st["state"] == "FAULT" and st["hal"]["link"]["reconnects"] >= 1
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"  # not before reset
            # The reader may first have reopened the dead pty; an operator's reset is refused until
            # the set-up succeeds on the live one, and is then accepted.
            deadline = time.monotonic() + 15
            while (reply := c.request("reset"))["ok"] is not True and time.monotonic() < deadline:
                assert reply["error"]["code"] == "reset_refused" and "reset refused" in reply["error"]["message"]
                time.sleep(0.3)
            assert reply["ok"] and reply["result"]["reset"] is True
            assert np.allclose(c.call("status")["position_deg"], [0, -90, 90, 90, 0], atol=0.01)  # where it really is
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["outcome"] == "done"
    finally:
        d.stop()
        if fw2 is not None:
            fw2.stop()
