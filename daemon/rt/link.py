"""The supervisor's handle on the real-time side: the same RtController, in its own process
(`ProcessRt`, pickd) or run inline by a loop thread on a simulated clock (`InlineRt`, tests).

Both deliver to the same two callbacks, in the order the tick produced them:
`on_tick(record)` (a numpy record of messages.tick_dtype) and `on_event(Event)`; and take commands
through `send(cmd)`. ProcessRt also reports the process's end (`on_exit(returncode)`) and a loop
that stopped ticking while its process lives (`on_stall(age_s)`).
"""

from __future__ import annotations

import os
import pickle
import select
import subprocess
import sys
import threading
import time

import numpy as np

from daemon.rt import messages as m
from daemon.rt.channel import (
    KIND_COMMAND,
    KIND_EVENT,
    KIND_TICK,
    FrameReader,
    send_frame,
)
from daemon.rt.controller import RtController


class RtGone(Exception):
    """The real-time process is not there to take a command."""


class _InlineSink:
    def __init__(self, link: InlineRt, dtype):
        self.link = link
        self.dtype = dtype

    def tick(self, sample: bytes) -> None:
        self.link.on_tick(np.frombuffer(sample, dtype=self.dtype))

    def event(self, name: str, **fields) -> None:
        self.link.on_event(m.Event(name, fields, time.monotonic_ns()))


class InlineRt:
    """The controller in this process, ticked by a RealTimeLoop thread (tests and benchmarks)."""

    def __init__(self, profile, hal, settings: m.RtSettings, on_tick, on_event, start_fault: str | None = None):
        self.on_tick, self.on_event = on_tick, on_event
        sink = _InlineSink(self, m.tick_dtype(profile.dof))
        self.controller = RtController(profile, hal, settings, sink, start_fault)
        self.loop = None

    def attach(self, loop) -> None:
        """The loop that ticks the controller (its after_tick sends the samples)."""
        self.loop = loop
        loop.tick = self.controller.tick
        loop.after_tick = lambda d, w, e: self.controller.after_tick(d, w, e, loop.ticks, loop.missed, loop.overruns)

    def send(self, cmd) -> None:
        self.controller.inbox.append(cmd)

    @property
    def alive(self) -> bool:
        return self.loop is not None and self.loop.running


class ProcessRt:
    def __init__(
        self,
        init: m.Init,
        dof: int,
        on_tick,
        on_event,
        on_exit,
        on_stall=None,
        dead_after_s: float = 0.5,
        pass_fds: tuple[int, ...] = (),
    ):
        self.init = init
        self.on_tick, self.on_event, self.on_exit, self.on_stall = on_tick, on_event, on_exit, on_stall
        self.dead_after_s = dead_after_s
        self.pass_fds = pass_fds
        self.dtype = m.tick_dtype(dof)
        self.proc: subprocess.Popen | None = None
        self._cmd_fd: int | None = None
        self._out_fd: int | None = None
        self._lock = threading.Lock()
        self._pump: threading.Thread | None = None
        self._closing = False
        self.last_wake_ns = 0
        self.starts = 0

    def start(self, init: m.Init | None = None) -> None:
        """Start a real-time process (again, after one ended) with this Init."""
        self.init = init or self.init
        cmd_r, cmd_w = os.pipe()
        out_r, out_w = os.pipe()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "daemon.rt.process", str(cmd_r), str(out_w)],
            pass_fds=(cmd_r, out_w, *self.pass_fds),
            stdin=subprocess.DEVNULL,
        )
        os.close(cmd_r)
        os.close(out_w)
        self._cmd_fd, self._out_fd = cmd_w, out_r
        self.starts += 1
        self.last_wake_ns = 0  # not ticking yet: the HAL's set-up may take seconds
        send_frame(cmd_w, KIND_COMMAND, pickle.dumps(self.init, protocol=5))
        self._pump = threading.Thread(target=self._run_pump, args=(self.proc, out_r), name="rt-pump", daemon=True)
        self._pump.start()

    def send(self, cmd) -> None:
        with self._lock:
            fd = self._cmd_fd
            if fd is None:
                raise RtGone("the real-time process is not running")
            try:
                send_frame(fd, KIND_COMMAND, pickle.dumps(cmd, protocol=5))
            except OSError as exc:
                raise RtGone(f"the real-time process is gone ({exc.strerror or exc})") from None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _run_pump(self, proc: subprocess.Popen, fd: int) -> None:
        reader = FrameReader(fd, blocking=False)
        stalled = False
        dtype = self.dtype
        while True:
            ready, _, _ = select.select([fd], [], [], 0.05)
            frames = reader.read() if ready else []
            for kind, payload in frames:
                if kind == KIND_TICK:
                    rec = np.frombuffer(payload, dtype=dtype)
                    self.last_wake_ns = int(rec[0]["wake_ns"])
                    stalled = False
                    self.on_tick(rec)
                elif kind == KIND_EVENT:
                    self.on_event(pickle.loads(payload))
            if reader.eof:
                break
            # Only after the pipe was drained: a pump that was itself starved sees the ticks it missed.
            # Not once asked to shut down: the loop ends its ticks then on purpose (the HAL shuts
            # down in order: program mode's takes longer than dead_after_s on its 9600-baud line).
            age = (time.monotonic_ns() - self.last_wake_ns) * 1e-9
            if (
                not frames
                and not self._closing
                and not stalled
                and self.last_wake_ns
                and age > self.dead_after_s
                and self.on_stall is not None
            ):
                stalled = True
                self.on_stall(age)
        rc = proc.wait()
        with self._lock:
            if self._cmd_fd is not None and self.proc is proc:
                os.close(self._cmd_fd)
                self._cmd_fd = None
        os.close(fd)
        if not self._closing:
            self.on_exit(rc)

    def shutdown(self, timeout_s: float = 10.0) -> int | None:
        """Ask the process to end (the HAL shut down in order); kill it when it does not."""
        self._closing = True
        try:
            self.send(m.Shutdown())
        except RtGone:
            pass
        if self.proc is None:
            return None
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        if self._pump is not None:
            self._pump.join(timeout=2.0)
        return rc
