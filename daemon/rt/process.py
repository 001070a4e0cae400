"""The real-time process: `python -m daemon.rt.process CMD_FD OUT_FD`, started by pickd.

It reads its Init from CMD_FD, then, in this order: moves to its own CPU when pickd gave it one
(daemon/rt/cpus.py), opens and configures the HAL, locks its memory (mlockall) when permitted,
freezes and switches off the cyclic garbage collector, takes SCHED_FIFO for itself when permitted
(threads it starts after inherit it), activates the HAL and runs the loop in its main thread.
Each tick reads whatever commands have arrived (never waiting for one still on its way), runs
the tick and writes the sample and any events to OUT_FD without blocking. At the end, every
thread goes back to normal priority before the teardown.

No other Python code runs here: no socket server, no recorder, no planner, no simulated physics
(the simulated MK2 is a process of its own). So nothing outside the tick can hold this
interpreter's lock when a deadline comes.

When pickd goes away (the command pipe reaches its end) the process stops the arm on its line,
waits until it is at rest (at most the rest timeout) and exits. SIGKILLed itself, it leaves the arm
to the controller's own watchdog; pickd sees the pipe close, goes to FAULT and starts another.
"""

from __future__ import annotations

import ctypes
import gc
import os
import pickle
import signal
import sys
import time

import daemon.core.smooth  # noqa: F401 - the classes Execute carries, loaded before the loop, never by a tick
from daemon.rt import messages as m
from daemon.rt.channel import KIND_EVENT, FrameReader, FrameWriter
from daemon.rt.clock import MonotonicClock
from daemon.rt.controller import RtController
from daemon.rt.cpus import drop_realtime, run_on
from daemon.rt.latency import CpuLatencyHold
from daemon.rt.loop import RealTimeLoop, take_realtime

MCL_CURRENT, MCL_FUTURE = 1, 2
IDLE_GC_S = 30.0  # with the collector off, cyclic garbage is collected only while no run is under way


class PipeSink:
    def __init__(self, writer: FrameWriter):
        self.writer = writer

    @property
    def dropped(self) -> int:
        return self.writer.dropped_ticks

    def tick(self, sample: bytes) -> None:
        self.writer.tick(sample)

    def event(self, name: str, **fields) -> None:
        self.writer.frame(KIND_EVENT, pickle.dumps(m.Event(name, fields, time.monotonic_ns()), protocol=5))


def lock_memory() -> str:
    """mlockall: no page of this process is ever swapped out or faulted in late."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            return "locked"
        return f"not locked ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as exc:
        return f"not locked ({exc})"


def _read_init(reader: FrameReader) -> m.Init:
    while True:
        frames = reader.read()
        if frames:
            return pickle.loads(frames[0][1])
        if reader.eof:
            sys.exit(1)


def _ready_fields(init: m.Init, controller, scheduling: str, memory: str, cpu_latency) -> dict:
    """How the process runs, for pickd's log and status (`loop`)."""
    return {
        "pid": os.getpid(),
        "scheduling": scheduling,
        "memory": memory,
        "cpu_latency": cpu_latency.describe,
        "cpus": sorted(os.sched_getaffinity(0)),
        "gc": "frozen, off while running",
        "backend": controller.hal.backend,
        # the least a motion's lead can be: the span alone (a motion's own is its table's lead_rows)
        "start_lead_s": controller.runs.lead_ticks(round(init.settings.span_s / init.settings.period_s))
        * init.settings.period_s,
    }


def main(argv: list[str]) -> int:
    cmd_fd, out_fd = int(argv[0]), int(argv[1])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's ^C goes to pickd, which stops us in order
    reader = FrameReader(cmd_fd, blocking=True)
    init = _read_init(reader)
    os.set_blocking(cmd_fd, False)
    writer = FrameWriter(out_fd)
    sink = PipeSink(writer)
    if init.cpu is not None:
        run_on(init.cpu)  # before the HAL starts its threads: they inherit it
    cpu_latency = CpuLatencyHold()  # kept open while the process runs (daemon/rt/latency.py)
    sys.setswitchinterval(0.0005)  # the link's reader threads hand the interpreter back quickly

    from hal import HardwareError, open_hardware
    from mk2spec.robot import default_profile, load_profile

    try:
        profile = load_profile(init.profile_path) if init.profile_path else default_profile()
        hal = open_hardware(init.backend, profile, init.hal_settings)
        hal.configure()
        # Everything slow before the hardware goes live: from activate on (a CANopen drive's
        # SYNC watchdog counts) nothing may stand between its set-up and the first tick. mlockall
        # and a full collection take the interpreter for tens of milliseconds, which the set-up's
        # keeper thread (SYNC and targets until the first tick) must not wait out.
        memory = lock_memory() if init.lock_memory else "not locked (not asked)"
        gc.collect()
        gc.freeze()
        gc.disable()
        # SCHED_FIFO from here on (the threads the HAL starts when it goes live inherit it; the
        # link's own threads take theirs as they start). Not before: at the real-time priority the
        # slow set-up above holds this CPU from every other real-time thread on it for as long as
        # it computes (tests/test_rt_cpu.py: a pickd started and stopped beside a running one).
        scheduling = take_realtime(init.realtime_priority)
        hal.activate()
    except (HardwareError, ValueError, OSError) as exc:
        sink.event("start_failed", error=str(exc))
        writer.flush()
        return 1
    controller = RtController(profile, hal, init.settings, sink, start_fault=init.start_fault)
    loop = _loop(init, reader, writer, sink, controller)
    sink.event("ready", **_ready_fields(init, controller, scheduling, memory, cpu_latency))
    writer.flush()
    try:
        loop.run()
    finally:
        controller.flush_events()
        try:
            hal.shutdown()
        except HardwareError as exc:
            sink.event("hal_shutdown_failed", level="error", error=str(exc))
        cpu_latency.release()
        drop_realtime()  # the teardown from here at normal priority (daemon/rt/cpus.py)
        sink.event("exited")
        os.set_blocking(out_fd, True)
        writer.flush()
    return 0


def _loop(init: m.Init, reader: FrameReader, writer: FrameWriter, sink: PipeSink, controller: RtController):
    """The fixed-rate loop around the controller's tick: the commands in, the tick, the sample
    out; a pickd that went away stops the arm, then the loop; garbage collected only at rest."""
    state = {"gone": False, "gone_ns": 0, "idle_gc_ns": time.monotonic_ns()}

    def tick(deadline_ns: int) -> None:
        for _kind, payload in reader.read():
            cmd = pickle.loads(payload)
            if isinstance(cmd, m.Shutdown):
                loop.stop(join=False)
            else:
                controller.inbox.append(cmd)
        if reader.eof and not state["gone"]:
            state["gone"], state["gone_ns"] = True, deadline_ns
            controller.fault("supervisor: pickd is gone (its command pipe closed)")
        controller.tick(deadline_ns)
        writer.flush()
        if state["gone"] and (
            controller.run is None or deadline_ns - state["gone_ns"] > init.settings.rest_timeout_s * 1e9
        ):
            loop.stop(join=False)
        if controller.run is None and deadline_ns - state["idle_gc_ns"] > IDLE_GC_S * 1e9:
            state["idle_gc_ns"] = deadline_ns
            gc.collect()

    loop = RealTimeLoop(
        tick,
        init.rate_hz,
        MonotonicClock(),
        init.settings.overrun_warning,
        on_overrun_limit=lambda n: sink.event("loop_overruns", level="warning", consecutive=n),
        after_tick=lambda d, w, e: controller.after_tick(d, w, e, loop.ticks, loop.missed, loop.overruns),
    )
    return loop


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
