"""The MK2 driver's set-up (hal/mk2/driver.py `_set_up`) on a noisy line, against the simulated
firmware on a real pty: a host that restarts onto a controller its predecessor left on numbered
lines, and a set-up line lost on the way."""

import time

import pytest
import serial

from hal.mk2.driver import Mk2SerialHardware
from mk2spec import protocol as wire
from tests.support.processes import FirmwareProcess

pytestmark = pytest.mark.hil


def _left_numbered(device: str) -> None:
    """What a host killed mid-session leaves: the controller on numbered lines (LINES 2)."""
    with serial.Serial(device, 115200, timeout=0.05) as port:
        port.write(wire.with_checksum("LINES 2"))
        time.sleep(0.3)
        assert b">" in port.read(200)  # taken: its prompt


@pytest.mark.parametrize(
    "flags, retries",
    [
        # the restarted host's LINES 1 garbled: refused for its checksum and sent again (before the
        # controller checked a line's checksum first, it refused it SEQUENCE REQUIRED, the host took
        # that for an old controller and its NOECHO was refused: seen as a failed soak restart)
        (("--corrupt-line", "LINES 1"), 0),
        # NOECHO's CR lost: its reply never comes, the set-up is tried again whole
        (("--join-line", "NOECHO"), 1),
    ],
)
def test_a_restarted_host_sets_up_on_numbered_lines_through_a_garbled_or_lost_line(profile, flags, retries):
    fw = FirmwareProcess("--pty", "PTY", *flags)
    hal = Mk2SerialHardware(profile, url=fw.device, baud=115200, rate_hz=200, reply_timeout_s=0.3)
    try:
        _left_numbered(fw.device)
        hal.configure()
        stats = hal.stats()
        assert stats["line_version"] == 2 and stats.get("setup_retries", 0) == retries, stats
        assert hal.command("VER")[0].startswith("MK2")
    finally:
        hal.shutdown()
        fw.stop()


def test_a_clean_set_up_counts_no_line_noise(profile):
    """The controller echoes lines until NOECHO, NOECHO's own too: its echo `NOECHO*hh` looks like
    a NAK frame of 9 bytes and was counted garbled by every driver's set-up ('nak: frame of 9 bytes,
    expected 6'). On a clean line a set-up and a stream's start count no noise at all."""
    fw = FirmwareProcess("--pty", "PTY")
    hal = Mk2SerialHardware(profile, url=fw.device, baud=115200, rate_hz=200)
    try:
        hal.configure()
        stats = hal.stats()
        noise = {k: stats.get(k, 0) for k in ("garbled", "bad_checksum", "naks", "checksum_retries")}
        assert noise == dict.fromkeys(noise, 0), stats
        assert hal.command("VER")[0].startswith("MK2")
    finally:
        hal.shutdown()
        fw.stop()
