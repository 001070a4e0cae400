"""The program driver's worker: the one thread that talks to the controller once it is set up.

In each turn it runs the urgent items (a run, a stop, a gripper command: ahead of everything and
between the chunks of an upload), the job it was woken for (a staged upload), the stamps asked
for (MSTAT), and, idle, the next step of the idle set-up (hal/mk2/idle_setup.py); between turns,
the polls (Q) at the driver's poll rate, none while the controller reports on its own and heard
the host lately. A recovery takes the link from it: no job runs meanwhile, and one under way
(for the controller that went away) is dropped before the set-up talks to the new one."""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import TYPE_CHECKING

from hal.base import HardwareError
from mk2spec import protocol as wire

if TYPE_CHECKING:
    from hal.mk2.program import Mk2ProgramHardware


class ProgramWorker:
    def __init__(self, hw: Mk2ProgramHardware) -> None:
        self._hw = hw
        self.jobs: queue.Queue = queue.Queue()
        # The gripper's commands, runs and stops: sent before any queued job and between the chunks
        # of an upload (a staged upload can keep the line busy for seconds; the tick times the gripper).
        self.urgent: deque = deque()
        self.recovering = False
        self.in_turn = False  # a job, an urgent item, the stamps or the idle set-up under way
        self.next_poll = 0.0
        self.poll_sent_t: float | None = None  # a poll awaiting its answer
        self._thread: threading.Thread | None = None

    # --- its thread ----------------------------------------------------------------------------
    def start(self) -> None:
        """A new controller: nothing queued for the old one; the thread started if it is not."""
        while not self.jobs.empty():
            self.jobs.get_nowait()
        if self._thread is None or not self._thread.is_alive():
            self._thread = threading.Thread(target=self._loop, name="mk2-program", daemon=True)
            self._thread.start()
        self.next_poll = time.monotonic()

    def join(self, timeout_s: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    def wake(self) -> None:
        """Look at the queues now (not at the next poll's time)."""
        self.jobs.put(lambda: None)

    def wake_if(self, needed: bool) -> None:
        if needed:
            self.wake()

    def _loop(self) -> None:
        hw = self._hw
        hw._realtime()  # late polls would trip the controller's host watchdog
        while not hw.link.closing.is_set():
            try:
                job = self.jobs.get(timeout=max(0.0, self.next_poll - time.monotonic()))
            except queue.Empty:
                job = None
            self.in_turn = True
            try:
                if not self.recovering:  # else the job was for the controller that went away
                    self._turn(job)
            finally:
                self.in_turn = False
            self.maybe_poll()

    def _turn(self, job) -> None:
        """The urgent items, the job, the stamps asked for, the idle set-up."""
        hw = self._hw
        self.run_urgent()
        if job is not None:
            try:
                job()
            except HardwareError as exc:
                self.job_failed(exc)
        self.run_urgent()
        hw.windowed.run_asks()
        if hw._idle and self.jobs.empty() and not self.urgent:
            hw.idle_setup.turn()

    def job_failed(self, exc: HardwareError) -> None:
        """A job's failure: the next read raises it (the motion it was for faults), unless a
        recovery took the link meanwhile (it was for the controller that went away)."""
        hw = self._hw
        if self.recovering:
            hw._report("program_dropped", level="info", error=str(exc))
            return
        hw._job_error = str(exc)
        hw._report("program_failed", error=str(exc))

    def run_urgent(self) -> None:
        while self.urgent and not self.recovering:
            try:
                self.urgent.popleft()()
            except HardwareError as exc:
                self.job_failed(exc)

    # --- the polls -----------------------------------------------------------------------------
    def maybe_poll(self) -> None:
        hw = self._hw
        now = time.monotonic()
        if now < self.next_poll or self.urgent:
            # (A run or a stop asked for goes first: a poll's answer, 49 bytes on the downlink,
            # would hold its first command back ~80 ms at 9600 baud.)
            return
        if hw.reports and now - hw.liveness.state_t < 1.5 / hw.poll_hz and now - hw._last_line_s < 0.2:
            # The controller reports on its own and heard the host lately (its host watchdog, and
            # its reports, which stop after 0.5 s of silence): no poll. Any line counts (an upload's
            # too: a keep-alive poll right after one held the next run's first line back).
            self.next_poll = now + 1.0 / hw.poll_hz
            return
        # The next poll's time moves on even while the link is down: left in the past, the wait for
        # jobs would time out at once, a SCHED_FIFO thread spinning (on a CPU shared with the
        # link's reader, which then never ran to reconnect).
        self.next_poll = max(self.next_poll + 1.0 / hw.poll_hz, now)
        if hw.link.port is None or hw.link.error:
            return
        self.send_poll()

    def send_poll(self) -> None:
        hw = self._hw
        try:
            with hw._command_lock:  # never while a command awaits its reply
                self.poll_sent_t = time.monotonic()
                hw._send(wire.Poll().encode())
            hw.counts["polls"] += 1
        except HardwareError:
            pass  # the read reports the lost link

    def fence_poll(self) -> None:
        """Before a command: an outstanding poll's answer in first (replies must pair up). When a
        command timed out and its replies may yet come (they would pair with this one's lines), a
        poll is sent to fence them off: its answer comes after them all, and the exchange drains
        them once it is in."""
        hw = self._hw
        if hw._late_replies and self.poll_sent_t is None:
            self.send_poll()
        sent = self.poll_sent_t
        if sent is not None:
            deadline = sent + hw.frame_s + hw.reply_timeout_s
            while self.poll_sent_t is not None and time.monotonic() < deadline:
                time.sleep(0.001)
            self.poll_sent_t = None
