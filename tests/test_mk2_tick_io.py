"""The MK2 stream driver's I/O from the tick (hal/mk2/driver.py): while the arm streams, the tick
reads the port itself and the reader thread is parked, so no other thread of the real-time process
wants the interpreter lock mid-tick; the tick's writes never wait. Against the simulated firmware on
a real pty, and a real pty that nobody reads."""

import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from hal import HardwareError, JointCommand
from hal.mk2.backend import open_mk2
from hal.mk2.driver import Mk2SerialHardware
from hal.mk2.serial_link import OUT_BACKLOG_MAX
from mk2spec import protocol as wire
from tests.support.processes import FirmwareProcess

pytestmark = pytest.mark.hil

PERIOD_S = 1 / 200


def _reader_function(hal) -> str:
    """The function the reader thread's innermost Python frame is in."""
    frame = sys._current_frames()[hal.link._reader.ident]
    names = []
    while frame is not None:
        names.append(frame.f_code.co_name)
        frame = frame.f_back
    return "/".join(names)


def _ticks(hal, n: int, q) -> list:
    z = np.zeros(len(q))
    states = []
    for _ in range(n):
        now = time.monotonic_ns()
        hal.write(JointCommand(q, z, z, now))
        states.append(hal.read(now))
        time.sleep(PERIOD_S)
    return states


@pytest.fixture
def streaming(profile):
    fw = FirmwareProcess("--pty", "PTY")
    hal = Mk2SerialHardware(profile, url=fw.device, baud=115200, rate_hz=200, reply_timeout_s=0.3)
    try:
        hal.configure()
        hal.activate()
        yield hal
    finally:
        hal.shutdown()
        fw.stop()


def _answers_since(hal, before: int, n: int) -> int:
    """The state frames read since `before`, once the last of n setpoints had the reply time to be
    answered: the tick reads only what has arrived, so the last ticks' answers come after the loop
    (later still when the firmware's process was descheduled for a while on a busy machine)."""
    end = time.monotonic() + hal.reply_timeout_s
    while hal.stats()["states"] - before < n and time.monotonic() < end:
        hal.read(time.monotonic_ns())
        time.sleep(0.002)
    return hal.stats()["states"] - before


def _wait(predicate, timeout_s: float = 2.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def test_while_streaming_the_tick_reads_and_the_reader_waits(streaming):
    hal = streaming
    q = hal.read(time.monotonic_ns()).position_rad.copy()
    assert _wait(hal.link.tick_reads.is_set), "the reader never handed the port's input to the tick"
    before = hal.stats().get("states", 0)
    states = _ticks(hal, 100, q)
    # every setpoint answered, read by the tick itself (the reader is parked: no state on its own)
    assert _answers_since(hal, before, 100) == 100
    assert "_park" in _reader_function(hal)
    assert max(abs(s.position_rad - q).max() for s in states[10:]) < 1e-3
    answered = [s for s in states[10:] if s.reference_rad is not None]
    assert len(answered) >= 80  # states pair with the setpoints they answer, by sequence number

    # an error hands the input back: the reader runs again, and recovery's commands get their replies
    hal.on_error("test")
    assert not hal.link.tick_reads.is_set()
    assert _wait(lambda: "_park" not in _reader_function(hal))
    assert hal.recover()
    assert _wait(hal.link.tick_reads.is_set)
    q = hal.read(time.monotonic_ns()).position_rad.copy()
    before = hal.stats()["states"]
    _ticks(hal, 40, q)
    assert _answers_since(hal, before, 40) == 40


def _drain(fd: int) -> bytes:
    """Everything the pty's master side has to give, until it stays empty for 0.1 s."""
    os.set_blocking(fd, False)
    got, quiet_since = b"", time.monotonic()
    while time.monotonic() - quiet_since < 0.1:
        try:
            got += os.read(fd, 1 << 16)
            quiet_since = time.monotonic()
        except BlockingIOError:
            time.sleep(0.005)
    return got


def test_a_tick_write_never_waits_for_a_port_nobody_reads(profile):
    """A controller that stopped reading: the tick's writes return at once; once more than
    OUT_BACKLOG_MAX bytes wait to go out, the link counts as lost (pyserial's own write would
    have blocked the tick for its write timeout)."""
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0.02, write_timeout=0.5)
    hal = Mk2SerialHardware(profile, url=os.ttyname(slave), baud=115200, rate_hz=200)
    hal.link.port = port
    frame = wire.SetpointFrame(1, (0,) * wire.AXES).encode()
    worst_s, sent = 0.0, 0
    try:
        with pytest.raises(HardwareError, match=r"mk2: the controller takes no more bytes \(\d+ waiting to go out\)"):
            for _ in range(1_000_000):
                t0 = time.perf_counter()
                try:
                    hal.link.send_from_tick(frame)
                finally:
                    worst_s = max(worst_s, time.perf_counter() - t0)
                sent += 1
        assert sent * len(frame) > 1000  # the kernel's buffer took what it could first
        assert len(hal.link.out_backlog) > OUT_BACKLOG_MAX
        assert worst_s < 0.05  # never pyserial's 0.5 s write timeout
        # what is left goes first once the port drains: the next frame is not cut into it
        _drain(master)
        hal.link.error = None
        backlog = hal.link.out_backlog
        hal.link.send_from_tick(frame)
        assert hal.link.out_backlog == b""
        assert _drain(master).endswith(backlog + frame)
    finally:
        port.close()
        os.close(master)


def _thread_cpu_s(tid: int) -> float:
    """A thread's CPU time (user + system) from /proc, in seconds."""
    fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_program_mode_threads_sleep_while_the_link_is_down(profile):
    """The controller gone: the poller waits for its next poll time instead of spinning (a
    SCHED_FIFO thread spinning starves the reader that would reconnect, on a CPU they share)."""
    fw = FirmwareProcess("--pty", "PTY")
    hal = open_mk2(profile, mode="program", url=fw.device, baud=9600, reply_timeout_s=0.3)
    try:
        hal.configure()
        hal.activate()
        fw.stop()
        assert _wait(lambda: hal.stats().get("link_lost", 0) >= 1, 5.0)
        time.sleep(0.3)
        threads = {t.name: t.native_id for t in threading.enumerate() if t.name in ("mk2-reader", "mk2-program")}
        assert set(threads) == {"mk2-reader", "mk2-program"}
        before = {name: _thread_cpu_s(tid) for name, tid in threads.items()}
        time.sleep(1.0)
        used = {name: _thread_cpu_s(tid) - before[name] for name, tid in threads.items()}
        assert all(s < 0.2 for s in used.values()), used
    finally:
        hal.shutdown()
