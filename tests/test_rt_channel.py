"""The hand-offs between the real-time process and pickd, on real pipes, and the simulated MK2
as a process of its own behind its fieldbus."""

from __future__ import annotations

import os
import pickle
import signal
import struct
import threading
import time

import numpy as np
import pytest

from daemon.rt.channel import (
    KIND_EVENT,
    KIND_TICK,
    FrameReader,
    FrameWriter,
    send_frame,
)
from hal import HardwareError, JointCommand, open_hardware
from hal.sim.fieldbus import SimulatedController


def send_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _until(predicate, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def pipe():
    r, w = os.pipe()
    yield r, w
    for fd in (r, w):
        try:
            os.close(fd)
        except OSError:
            pass


def test_a_full_pipe_never_blocks_the_writer_and_keeps_events_in_order(pipe):
    r, w = pipe
    writer = FrameWriter(w)
    sample = bytes(396)
    t0 = time.perf_counter()
    sent = sum(writer.tick(sample) for _ in range(20_000))  # nobody reads: the pipe fills up
    writer.frame(KIND_EVENT, pickle.dumps("fault"))  # an event is kept, even now
    dropped_before = writer.dropped_ticks
    assert not writer.tick(sample)  # a tick offered behind a pending event is dropped, not queued
    assert time.perf_counter() - t0 < 5.0  # (it never waited: 20000 writes into a full pipe)
    assert sent < 20_000 and writer.dropped_ticks == dropped_before + 1 == 20_000 - sent + 1
    assert writer.pending_bytes > 0
    reader = FrameReader(r)
    frames = []
    while len(frames) < sent + 1:
        frames += reader.read()
        writer.flush()
    kinds = [k for k, _ in frames]
    assert kinds == [KIND_TICK] * sent + [KIND_EVENT] and pickle.loads(frames[-1][1]) == "fault"
    assert writer.pending_bytes == 0


def test_a_frame_still_on_its_way_waits_for_the_next_read(pipe):
    r, w = pipe
    reader = FrameReader(r)
    payload = pickle.dumps(np.arange(30_000.0))  # larger than one read and than PIPE_BUF
    frame = struct.pack("<BI", 3, len(payload)) + payload
    os.write(w, bytes(frame[:1000]))
    assert reader.read() == []  # incomplete: nothing yet, and no waiting for the rest
    rest = threading.Thread(target=send_all, args=(w, bytes(frame[1000:])))
    rest.start()
    got = []
    while not got:
        got = reader.read()
    rest.join()
    assert np.array_equal(pickle.loads(got[0][1]), np.arange(30_000.0))


def test_send_frame_writes_whole_frames_through_a_slow_reader(pipe):
    r, w = pipe
    payload = os.urandom(300_000)  # several pipe-fulls
    t = threading.Thread(target=send_frame, args=(w, 3, payload))
    t.start()
    reader = FrameReader(r)
    got = []
    while not got:
        got = reader.read()
        time.sleep(0.001)
    t.join()
    assert got == [(3, payload)]


def test_the_simulated_controller_is_hardware_of_its_own(profile):
    """The fieldbus HAL against a real firmware_sim.fieldbus process: setpoints with their look-ahead
    move the arm on the controller's own clock (a host that stalls within the look-ahead changes
    nothing: this machine stalls a test 50-240 ms now and then); a controller that stops answering
    is a lost link, named; a lone setpoint while moving, then silence, stops the arm (WATCHDOG)
    and needs a reset."""
    sim = SimulatedController(None, {})
    hal = open_hardware("sim-fieldbus", profile, sim.hal_settings)
    try:
        hal.configure()
        hal.activate()
        start = hal.read(time.monotonic_ns()).position_rad
        assert np.allclose(start, profile.home_rad, atol=1e-3)
        v = np.zeros(5)
        v[0] = 0.2
        step_ns, ahead = 4_000_000, 75  # 250 Hz, 0.3 s ahead of each tick, as pickd's table sends

        def row(j):
            return np.concatenate((start + v * (j * 0.004), v, np.zeros(5)))

        t0 = time.monotonic_ns()
        for k in range(50):  # 0.2 rad/s on joint 1 for 0.2 s
            now = t0 + k * step_ns
            time.sleep(max(0.0, (now - time.monotonic_ns()) * 1e-9))
            rows = np.array([row(j) for j in range(k + 1, k + 1 + ahead)])
            hal.write(JointCommand(start + v * (k * 0.004), v, np.zeros(5), now, rows, step_ns))
        st = hal.read(time.monotonic_ns())
        elapsed_s = (time.monotonic_ns() - t0) * 1e-9
        # behind the reference by the PID's lag (~50 ms at 0.2 rad/s), never ahead of it
        assert not st.faults and st.moving, st.faults
        assert 0.03 < st.position_rad[0] - start[0] < 0.2 * elapsed_s + 1e-3, (st.position_rad[0], elapsed_s)
        # the rows run out while moving: the stop on their path, braking within the bounds
        assert _until(lambda: not hal.read(time.monotonic_ns()).moving)
        assert "UNDERRUN" in hal.read(time.monotonic_ns()).faults
        assert hal.recover() is True and _until(lambda: not hal.read(time.monotonic_ns()).faults)
        here = hal.read(time.monotonic_ns()).position_rad
        hal.write(JointCommand(here, v, np.zeros(5), time.monotonic_ns()))  # moving, then nothing more
        time.sleep(0.3)  # no setpoint for 300 ms (the watchdog is 50 ms)
        st = hal.read(time.monotonic_ns())
        assert "WATCHDOG" in st.faults and not st.moving
        assert hal.recover() is True  # at rest: the controller clears its fault
        assert _until(lambda: not hal.read(time.monotonic_ns()).faults)  # in the states that follow
        os.kill(sim.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(0.45)
            with pytest.raises(
                HardwareError,
                match=r"sim: no state from the simulated controller for 0\.\d+ s "
                r"\(timeout 0\.300 s\)",
            ):
                hal.read(time.monotonic_ns())
        finally:
            os.kill(sim.proc.pid, signal.SIGCONT)
    finally:
        hal.shutdown()
        sim.close()
    assert sim.proc.returncode is not None
