"""The MK2 driver in program mode (the paper's way, at 9600 baud): the HAL backend "mk2" with
`mode = "program"`.

The daemon hands over the whole timed path (`run_trajectory`). A worker thread uploads every
segment as a position vector of points equally spaced in time along its profile (DIMP, SETPV),
then queues one MOVES per segment with its duration; the controller interpolates them
(mk2spec/spline.py), stops at each via point until in position and goes on. The worker polls
(Q) at `poll_hz` throughout; each P frame carries the controller's clock, so a state that is
up to a poll period old is compared with the reference *at the instant it was sampled* (the
supervisor's following-error check uses JointState.reference_rad), and the motion's start and
arrival are the controller's own timestamps (1 ms), not the poll's.

Faults: a poll not answered in time, a *** reply to the upload, or the port vanishing is a
HardwareError at the next read. A stop (the operator's or a fault's) sends A: the controller
stops along the current line and drops the rest. If the host falls silent the controller stops
by itself (its host watchdog, firmware_sim.controller).
"""

from __future__ import annotations

import math
import time

import numpy as np

from hal.base import (
    HardwareError,
    JointCommand,
    JointState,
    LifecycleError,
)
from hal.mk2.banks import VectorBanks
from hal.mk2.clock import ControllerClock, FrameVelocity
from hal.mk2.driver import Mk2SerialHardware
from hal.mk2.follow import Frame, ProgramFollower
from hal.mk2.idle_setup import IdleSetup
from hal.mk2.liveness import ControllerLiveness
from hal.mk2.program_settings import HOST_WATCHDOG_S, check_settings
from hal.mk2.queue_mirror import Program, QueuedGrip, QueueMirror
from hal.mk2.upload import PointSettings
from hal.mk2.uploader import ProgramUploader
from hal.mk2.windowed import WindowedLines
from hal.mk2.worker import ProgramWorker
from hal.parts import TrajectoryQueue
from mk2spec import protocol as wire
from mk2spec.tagged import Tagged


class Mk2ProgramHardware(Mk2SerialHardware):
    mode = "program"
    setpoint_sink = None  # the controller runs the motions: its trajectory_queue (QGRIP, "Chaining")

    def __init__(
        self,
        profile,
        url: str = "/dev/ttyUSB0",
        baud: int = 9600,
        mode: str = "program",
        poll_hz: float | None = None,
        point_interval_s: float = 0.04,
        max_point_interval_s: float = 0.12,
        point_tolerance_deg: float = 0.05,
        reports: bool = True,
        streamed_start: bool = True,
        stream_lead_s: float = 0.2,
        host_watchdog_s: float = HOST_WATCHDOG_S,
        **kw,
    ):
        # Default: as fast as half the downlink carries (8 Hz at 9600 baud), at most 20 Hz.
        self.poll_hz = min(20.0, wire.max_poll_rate_hz(baud)) if poll_hz is None else float(poll_hz)
        self.point_interval_s = point_interval_s
        self.max_point_interval_s = max_point_interval_s
        self.point_tolerance_deg = point_tolerance_deg
        # The controller sends its state every poll period unasked (REPORT): no poll then waits
        # between the upload's lines, so the uplink carries points only. False: the host polls.
        self.reports = bool(reports)
        # A motion the arm waits for starts before its last points are up (MOVES ... STREAM), each
        # point due stream_lead_s before the controller's spline needs it; a late one stops the arm
        # (the controller latches LATE POINT). Needs the reports: the arm moves while the line uploads.
        self.streamed_start = bool(streamed_start)
        self.stream_lead_s = stream_lead_s
        self.host_watchdog_s = host_watchdog_s
        self._last_line_s = 0.0
        self._mirror = QueueMirror()
        self._abort_answered_s = 0.0  # the last A's answer (inf: an A on its way)
        super().__init__(profile, url=url, baud=baud, mode=mode, **kw)
        self.trajectory_queue = TrajectoryQueue(self)
        check_settings(point_interval_s, max_point_interval_s, point_tolerance_deg, stream_lead_s, host_watchdog_s)
        self._point_settings = PointSettings(point_interval_s, max_point_interval_s, math.radians(point_tolerance_deg))
        self.worker = ProgramWorker(self)  # the link's jobs, urgent items and polls, in its thread
        self._program: Program | None = None
        self.banks = VectorBanks()
        self._pstate: wire.ProgramState | None = None
        self._job_error: str | None = None
        self._clock = ControllerClock()
        self._follower = ProgramFollower(self._mirror, self._clock)
        self._uploader = ProgramUploader(self)
        self.windowed = WindowedLines(self, baud)  # the lines with several in flight, the MSTAT asks
        self._frame_velocity = FrameVelocity(profile.dof)
        self.frame_s = 10.0 * wire.PROGRAM_STATE_BYTES / baud
        self.liveness = ControllerLiveness(self.reply_timeout_s, self.poll_hz, self.frame_s, self.reports)
        self.upload_s: float | None = None
        self._idle = False  # the controller has nothing to run (the followed program finished, none queued)
        self.idle_setup = IdleSetup(self)  # what the controller is told while the arm rests

    def _check_rate(self) -> None:
        limit = wire.max_poll_rate_hz(self.baud)
        if self.poll_hz > limit:
            raise ValueError(
                f"hal.mk2.poll_hz: {self.poll_hz:g} Hz needs more than {self.baud} baud carries "
                f"({limit:.1f} Hz at most: {wire.PROGRAM_STATE_BYTES}-byte answers on half the line)"
            )

    # --- the reader's side ---------------------------------------------------------------------
    def _dispatch(self, msg) -> None:
        if isinstance(msg, wire.ProgramState):
            self.counts["states"] += 1
            self._pstate = msg
            self.liveness.read_state(time.monotonic())
            self.worker.poll_sent_t = None
            self._late_replies = 0  # the controller answers in order: whatever was owed came before this
            return
        if isinstance(msg, wire.Prompt) or (isinstance(msg, Tagged) and isinstance(msg.msg, wire.Prompt)):
            self.liveness.heard()  # an upload's replies show the link lives too
        super()._dispatch(msg)
        # The poll's answer came but was not readable (a state frame the noise garbled), or the poll
        # itself was refused for its checksum (a prompt no command owes; its lines are drained
        # before the next command). Either way nothing more answers it: the next command need not
        # wait out the reply timeout, a silence the controller's host watchdog (0.5 s on an MK2)
        # would count on top of the upload's own.
        if isinstance(msg, wire.Garbled) and msg.looks_like is wire.LineKind.PROGRAM_STATE:
            self.worker.poll_sent_t, self._late_replies = None, 0
            self.liveness.heard()  # the controller spoke: the line lives, its state is unread
        elif isinstance(msg, wire.Prompt):
            if self._late_replies:
                self._late_replies -= 1  # a reply to a command that timed out, come late
            else:
                self.worker.poll_sent_t = None

    def _before_command(self) -> None:
        self.worker.fence_poll()  # a poll's answer in first: replies must pair up

    def _send(self, data: bytes) -> None:
        super()._send(data)
        self._last_line_s = time.monotonic()  # any line feeds the controller's host watchdog
        self.counts["lines_sent"] += 1  # what the line's falters are counted against (line_noise)

    @property
    def line_factor(self) -> float:
        """How much longer points take to go up than the baud rate says (hal/mk2/line_rate.py),
        the first measured while idle (IdleSetup.measure_line); a streamed start plans with it."""
        return self.windowed.rate.factor

    def expect_arrival_tolerance(self, arrival_tolerance_rad: float) -> None:
        super().expect_arrival_tolerance(arrival_tolerance_rad)
        self.worker.wake_if(self.idle_setup.expect(arrival_tolerance_rad))

    # --- the controller's queue ------------------------------------------------------------------
    def _on_queue_trajectory(self, trajectory, arrival_tolerance_rad: float, key: str | None) -> None:
        program = self.banks.staged.pop(key, None) if key is not None else None
        if program is None or program.aborted:
            program = Program(bank=self._free_bank())
        key = key if key is not None else f"queued-{id(program)}"
        stream = self._streams_next() and not self._mirror.chain
        self._mirror.chain[key] = program
        self._idle = False
        requested = time.monotonic()
        up = self._uploader
        self._mirror.after_tail(
            program,
            lambda: up.run(trajectory, arrival_tolerance_rad, program, requested, queued=True, stream=stream),
            self.worker.urgent,
        )
        self.worker.wake()

    def _streams_next(self) -> bool:
        """Whether the motion asked for now starts streamed: the controller has nothing to run
        (the arm would wait for the whole upload) and its reports watch the arm meanwhile."""
        return (
            self.streamed_start
            and self.reports
            and self._idle
            and (self._mirror.tail is None or self._mirror.tail.sent)
        )

    def _on_follow_trajectory(self, key: str) -> None:
        program = self._mirror.chain.pop(key, None)
        if program is None:
            raise HardwareError(f"mk2: no motion {key!r} is queued on the controller")
        self._program, self._job_error = program, None

    def _on_drop_queued(self) -> None:
        self.idle_setup.prepared = False  # the next run clears the controller's queue (a halted one too)
        self._mirror.drop()

    def _abort(self) -> None:
        self.command("A")
        # The P frames after its answer were sampled after the controller took it (one downlink, in
        # order); one sent before, in a pause between two segments, shows an arm at rest that the
        # controller then moves on.
        self._abort_answered_s = time.monotonic()

    # --- lifecycle hooks -----------------------------------------------------------------------
    def _start(self) -> None:
        self.command("CLRBUF")
        self.command(f"REPORT {round(1000.0 / self.poll_hz) if self.reports else 0}")
        self.command(f"HOSTWD {round(1000.0 * self.host_watchdog_s)}")
        self._program, self._job_error = None, None
        self.banks.forget()  # a new controller has no vectors
        self._on_drop_queued()  # nor a queue
        self._idle, self.idle_setup.prepared = False, False
        self._mirror.reset(ids=self.line_version == 2)  # a new controller's queue, numbered by us or by it
        self._abort_answered_s = 0.0  # a new controller: no stop of ours pending on it
        self._pstate = None
        self._clock.reset()
        self._frame_velocity.reset()
        self.worker.start()
        self._idle = True
        deadline = time.monotonic() + self.command_timeout_s
        while self._pstate is None and time.monotonic() < deadline:
            time.sleep(0.005)
        if self._pstate is None:
            raise HardwareError(f"mk2: no answer to the first poll within {self.command_timeout_s:.1f} s")

    def _on_deactivate(self) -> None:
        pass

    def _on_write(self, cmd: JointCommand) -> None:
        raise LifecycleError("mk2 program mode: motions are whole trajectories (run_trajectory), not setpoints")

    def _in_use(self) -> tuple[Program | None, ...]:
        """The running (or last) program and the queued ones: their banks are not free."""
        return (self._program, *self._mirror.chain.values())

    def _free_banks(self) -> list[str]:
        return self.banks.free(self._in_use())

    def _free_bank(self) -> str:
        return self.banks.take(self._in_use())

    def _on_stage_trajectory(self, key: str, trajectory) -> None:
        """Upload the points of a motion to come, behind those staged before it (in order: the
        line keeps busy while the arm runs)."""
        if key in self.banks.staged:
            return
        program = Program(bank=self._free_bank())
        self.banks.staged[key] = program
        self.worker.jobs.put(lambda: self._uploader.send_points(trajectory, program))

    def _on_run_trajectory(self, trajectory, arrival_tolerance_rad: float, key: str | None = None) -> None:
        program = self.banks.take_staged(key)
        if program is None or program.aborted:
            program = Program(bank=self._free_bank())
        stream = self._streams_next()
        self._program, self._job_error, self._idle = program, None, False
        self._mirror.tail = program  # what is queued next goes out after its MOVES
        requested = time.monotonic()
        # Ahead of the staged uploads queued for the worker: between two of their chunks at worst.
        self.worker.urgent.append(
            lambda: self._uploader.run(trajectory, arrival_tolerance_rad, program, requested, stream=stream)
        )
        self.worker.wake()

    def _gripper_command(self, close: bool, queued: bool = False) -> None:
        """OPEN / CLOSE go out from the worker, between polls and uploads (the tick never waits).
        Queued: QGRIP after everything queued on the controller, which runs it when the motion
        before it is in position."""
        if queued:
            grip = QueuedGrip(close)
            self._mirror.qgrips.append(grip)
            self._mirror.after_tail(grip, lambda: self._uploader.send_qgrip(grip), self.worker.urgent)
            self.worker.wake()
            self.counts["gripper_commands"] += 1
            return
        verb = "CLOSE" if close else "OPEN"
        self.end_effector.moved_ns = None  # until a poll shows the movement and its stamp

        def send() -> None:
            self.command(verb)
            if self.end_effector.moved_ns is None:  # the answer came back: it began at most this long ago
                self.end_effector.moved_ns = time.monotonic_ns()

        self.worker.urgent.append(send)
        self.worker.wake()
        self.counts["gripper_commands"] += 1

    def _gripper_code(self) -> int:
        ps = self._pstate
        return 0 if ps is None else ps.gripper

    def _abort_programs(self) -> None:
        """The running program, the staged ones (their uploads stop: nothing runs after a stop)
        and the queued ones (A drops the controller's queue) are all dropped."""
        for program in (self._program, *self.banks.staged.values()):
            if program is not None:
                program.aborted = True
        self._on_drop_queued()

    def _on_stop_trajectory(self) -> None:
        self._abort_programs()
        self._abort_answered_s = math.inf  # until its answer: no state shows the arm stopped
        self.worker.urgent.append(self._abort)  # ahead of any queued upload, between its chunks at worst
        self.worker.wake()

    def _on_error(self, reason: str) -> None:
        # The supervisor has already sent the stop (stop_trajectory) for a running motion; with the
        # link gone the controller's own host watchdog stops it. Nothing is streamed to cut off.
        pass

    def _on_recover(self) -> bool:
        """The link and the controller set up again, the worker kept off the line meanwhile: what
        it had under way or queued was for the controller before the fault (maybe another one, on
        the same port, with none of its vectors) and is dropped, never sent to the new one."""
        self.worker.recovering = True
        try:
            self._abort_programs()
            for program in (self._program, *self.banks.staged.values()):
                if program is not None:
                    program.run_when_uploaded = None  # its run faulted with the link
            self.worker.urgent.clear()
            deadline = time.monotonic() + self.command_timeout_s + self.reply_timeout_s + 1.0
            while self.worker.in_turn and time.monotonic() < deadline:  # its lines in flight answered, or timed out
                time.sleep(0.01)
            if self.worker.in_turn:
                self._report("recover_failed", error="the link's worker is still busy with the last job")
                return False
            return super()._on_recover()
        finally:
            self.worker.recovering = False

    def _on_shutdown(self) -> None:
        self.link.closing.set()
        self.worker.join(timeout_s=2)
        super()._on_shutdown()

    # --- reading -------------------------------------------------------------------------------
    def _on_read(self, now_ns: int) -> JointState:
        if self.link.error:
            raise HardwareError(f"mk2: {self.link.error}")
        if self._job_error:
            raise HardwareError(f"mk2: {self._job_error}")
        ps, t_recv = self._pstate, self.liveness.state_t
        if ps is None:
            raise HardwareError("mk2: no program-mode state yet")
        self.liveness.check(time.monotonic(), self.counts)
        clock_s = self._clock.observe(ps.clock_ms, t_recv, self.frame_s)
        q = np.array(ps.counts, dtype=float) * self.profile.rad_per_count
        velocity = self._frame_velocity.update(clock_s, q)
        program = self._program
        frame = Frame(ps, t_recv, clock_s, self._mirror.full_index(ps.motion, program))
        if program is not None and t_recv > self._mirror.cleared_t and ps.started_ms != wire.NO_TIME:
            self._check_known(frame.full)
            self.worker.wake_if(self._mirror.watch(frame.full))  # the stamps of what the controller is past
        ref, progress = None, None
        if program is not None:
            followed = self._follower.follow(program, frame, self._abort_answered_s)
            ref, progress, self._idle = followed.reference_rad, followed.progress, followed.idle
        self._follower.gripper_stamps(self.end_effector, frame)
        faults = (ps.fault_name or "FAULT",) if ps.status & wire.ST_FAULT else ()
        return JointState(
            now_ns,
            clock_s,
            q,
            velocity,
            np.array(ps.counts),
            bool(ps.status & wire.ST_IN_POSITION),
            bool(ps.status & wire.ST_MOVING),
            faults,
            ref,
            progress,
        )

    def _check_known(self, item: int) -> None:
        """With ids the host knows what the arm executes: an item it never gave an id to is a
        protective stop naming it (never followed as if it were another)."""
        if self._mirror.ids and item >= self._mirror.next_index:
            self.counts["unknown_items"] += 1
            raise HardwareError(
                f"mk2: the controller runs queue item {item} (id {item & 0xFF:02X}), which this host never queued "
                f"(its last: {self._mirror.next_index - 1})"
            )

    def stats(self) -> dict:
        out = super().stats()
        if self.upload_s is not None:
            out["last_upload_s"] = round(self.upload_s, 3)
        if self.windowed.rate.measured:
            out["line_factor"] = round(self.line_factor, 3)
        return out
