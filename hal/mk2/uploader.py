"""The program-mode upload, sent: a run's or a staged motion's points into its bank of vectors
and its MOVES onto the controller's queue (docs/mk2-protocol.md, "Program mode", "Streamed
start", "Chaining"). The driver (hal.mk2.program) owns the link, its worker and the mirror of the
controller's queue; this is what its worker does for one motion."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from hal.base import HardwareError
from hal.mk2.errors import ControllerRefused
from hal.mk2.line_noise import LineNoise
from hal.mk2.queue_mirror import Program, QueuedGrip
from hal.mk2.upload import SegmentUpload, plan_upload
from hal.mk2.upload import line as _line
from mk2spec import protocol as wire
from mk2spec.spline import stream_prefix

if TYPE_CHECKING:
    from hal.mk2.program import Mk2ProgramHardware

UPLOAD_WINDOW = 4  # program-mode commands in flight: ~160 bytes, within an ACL controller's input buffer
FALTER_MEMORY_S = 30.0  # a line that refused or lost a line this recently may do it again mid-stream


class ProgramUploader:
    def __init__(self, hw: Mk2ProgramHardware):
        self._hw = hw
        self._falters = (0, -1e9)  # the line's refusals and resends so far, and when they last grew
        self.noise = LineNoise(FALTER_MEMORY_S)  # what the line's falters cost a streamed start

    def stream_lead_s(self, line_bytes: int) -> float:
        """How long before the controller needs it each streamed point is due: the setting, and,
        on a line that faltered within FALTER_MEMORY_S, one resend more (its reply timeout and
        the window again: a streamed start's points went up late on a noisy line, `LATE POINT` in
        the short program soak, docs/reliability.md). A clean line pays nothing."""
        hw = self._hw
        seen = hw.counts["line_resends"] + hw.counts["checksum_retries"] + hw.counts["timeouts"]
        now = time.monotonic()
        if seen != self._falters[0]:
            self._falters = (seen, now)
        if now - self._falters[1] > FALTER_MEMORY_S:
            return hw.stream_lead_s
        resend_s = hw.reply_timeout_s + UPLOAD_WINDOW * 10.0 * hw.line_factor * line_bytes / hw.baud
        return hw.stream_lead_s + resend_s

    def send_points(
        self,
        trajectory,
        program: Program,
        for_run: bool = False,
        start=None,
        queued: bool = False,
        from_rest: bool = False,
        band: str | None = None,
    ) -> None:
        """DIMP and SETPV for every segment into the program's bank of vectors. While another
        program moves the arm (staging), a poll goes out between every few lines, so the arm
        stays watched. A staged upload goes in chunks of a few lines, so that a run asked for
        meanwhile (urgent) goes out between them; the points of the run itself go back to back.
        A DIMP goes alone: resent after a checksum refusal behind points already in flight, it
        would clear them.

        `start(line)` sends a MOVES: each segment's goes out as soon as its motion can run (the
        run's MOVES go one by one behind their points, not all after the last point), and as a
        streamed start (`MOVES ... STREAM`) when the arm would otherwise wait for the line: in the
        stream of its points, once those it must hold are out (stream_prefix, given when the
        controller can be done with what is queued before it), the rest right behind it.
        `queued`: on the controller's queue (a MOVES refused there as halted drops the program);
        `from_rest`: nothing runs before it; `band`: an ARRIVAL line to go with the first
        segment's points (after its MOVES when streamed: the band is read when a motion ends)."""
        hw = self._hw
        if program.points_ready or program.aborted:
            return  # a staged job whose run sent its points already, or a program dropped
        program.uploading = True
        try:
            started = time.monotonic()
            segments, defined = plan_upload(
                trajectory, program.bank, hw.profile, hw._point_settings, hw.banks.usable(program), hw.banks.preset
            )
            for sg in segments:
                hw.banks.preset.pop(sg.vector, None)  # used now, or overwritten
                program.motions.append(sg.motion)
                if start is None:
                    program.moves.append(sg.moves())
            # Beside a moving arm: see beside_timeout_s. A failed upload goes again when its motion
            # runs (once the arm moves: the arm stops).
            line_s = 10.0 * max(len(sg.setpv[0]) for sg in segments) / hw.baud
            extra = [] if band is None else [band]  # with the first segment's points
            for sg in segments:
                if not self.send_segment(program, sg, start, queued, from_rest, for_run, line_s, extra):
                    return
                extra = []
            program.upload_s = time.monotonic() - started
            program.points_ready = True
            hw.banks.points.update(defined)
            program.defined = len(defined)
            hw.counts["points_uploaded"] += sum(len(m.points_rad) for m in program.motions)
        except HardwareError as exc:
            program.error = str(exc)  # the motion it was for fails when it runs, not the one moving now
        finally:  # also after a return on abort: a run deferred to the upload's end must still end
            program.uploading = False
            run, program.run_when_uploaded = program.run_when_uploaded, None
            if run is not None:
                run()

    def send_segment(
        self,
        program: Program,
        sg: SegmentUpload,
        start,
        queued: bool,
        from_rest: bool,
        for_run: bool,
        line_s: float,
        extra: list[str],
    ) -> bool:
        """One segment's DIMP, points and (with `start`) MOVES, streamed where that starts the
        arm sooner; False once the program was dropped."""
        hw = self._hw
        if sg.dimp is not None:
            self.send_lines(program, [sg.dimp], for_run, line_s, window=1)
        setpv = list(sg.setpv)
        # From rest the MOVES goes among its points; queued behind other motions, alone once the
        # points before it are answered (docs/reliability.md: a known limit there).
        among = start is not None and from_rest
        held = sg.points if start is None else self.streamed_prefix(sg, among, extra)
        if held < sg.points:
            held -= sg.preset  # in lines to send
            streamed = sg.moves(stream=True)
            program.moves.append(streamed)
            program.streamed = (program.streamed or 0) + 1
            if among:
                # The MOVES among its points, no reply awaited (the controller takes the points set
                # since the vector's last MOVES, whatever their order): the arm moves from its
                # answer on, so every reply is awaited as beside a moving arm.
                sent_s, (line,) = hw._mirror.moves_going(program, [streamed])
                taken = {line: lambda: hw._mirror.moves_taken(program, [streamed], sent_s)}
                try:
                    hw.windowed.upload(
                        setpv[:held] + [line] + extra + setpv[held:],
                        self.beside_timeout_s(line_s),
                        taken,
                        dropped=lambda: program.aborted,
                    )
                except HardwareError as exc:
                    if not self.halted(program, exc, queued):
                        raise
            else:
                self.send_lines(program, setpv[:held], for_run, line_s)
                if not program.aborted:
                    start(streamed)
                    self.send_lines(program, extra + setpv[held:], for_run, line_s)
            return not program.aborted
        self.send_lines(program, extra + setpv, for_run, line_s)
        if start is not None and not program.aborted:
            moves = sg.moves()
            program.moves.append(moves)
            start(moves)
        return not program.aborted

    def streamed_prefix(self, sg: SegmentUpload, among: bool, extra: list[str]) -> int:
        """How many of the segment's points go before its MOVES ... STREAM (mk2spec.spline.
        stream_prefix, with the line's measured rate); all of them: no streamed start."""
        hw = self._hw
        moves_s = 10.0 * hw.line_bytes(sg.moves(stream=True)) / hw.baud  # the MOVES' own line
        # alone: its answer ("Done.", the prompt) too, maybe behind a P frame (and the ARRIVAL behind it)
        reply_s = moves_s if among else moves_s + hw.frame_s + 100.0 / hw.baud
        lines = [hw.line_bytes(text) for text in sg.setpv]
        # The line's time per byte, stretched by what its falters lately cost (hal/mk2/line_noise.py).
        byte_s = 10.0 * hw.line_factor / hw.baud
        c = hw.counts
        self.noise.note(time.monotonic(), c["lines_sent"], c["line_resends"] + c["checksum_retries"], c["timeouts"])
        byte_s *= self.noise.factor(byte_s * max(lines, default=0), hw.reply_timeout_s)
        return stream_prefix(
            [0] * sg.preset + lines,
            sg.duration_ms / 1000.0 / (sg.points - 1),
            byte_s,
            self.stream_lead_s(max(lines, default=0)),
            reply_s=reply_s + sum(10.0 * hw.line_bytes(text) / hw.baud for text in extra),
            earliest_s=max(0.0, (hw._mirror.queue_free_s or 0.0) - time.monotonic()),
        )

    def watched(self, program: Program) -> bool:
        """The arm moves (another program, or this one started): per batch."""
        hw = self._hw
        running = hw._program
        return program.live_after_s is not None or bool(
            running is not None and running is not program and running.live_after_s
        )

    def beside_timeout_s(self, line_s: float) -> float | None:
        """How long a line uploaded beside the moving arm goes again before the motion faults. On
        numbered lines with the controller reporting on its own, the command's whole timeout (None),
        the line sent again every reply time: nothing waits on it (the states come unasked, a stop
        goes between two lines), and a point given up stops the arm where a late one would only
        latch LATE POINT if it were needed by then (docs/mk2-protocol.md). Else a line and a reply:
        unnumbered lines hold the polls while one awaits its reply."""
        hw = self._hw
        return None if hw.reports and hw.line_version == 2 else hw.reply_timeout_s + line_s

    def send_lines(
        self, program: Program, lines: list[str], for_run: bool, line_s: float, window: int = UPLOAD_WINDOW
    ) -> None:
        """Lines of the program's upload, in chunks (a run asked for meanwhile goes between two);
        beside a moving arm with replies awaited no longer than a line and a reply, and, where the
        controller does not report on its own, a poll between the chunks."""
        hw = self._hw
        if not lines:
            return
        chunk = len(lines) if hw.reports or (for_run and not self.watched(program)) or window == 1 else UPLOAD_WINDOW
        for i in range(0, len(lines), chunk):
            if program.aborted:
                return
            hw.worker.run_urgent()  # a run asked for meanwhile may have started the arm
            beside = self.watched(program)
            timeout_s = self.beside_timeout_s(line_s) if beside else None
            if hw.reports and window > 1:
                hw.windowed.upload(lines[i : i + chunk], timeout_s)
            else:
                hw.windowed.batch(lines[i : i + chunk], window, timeout_s)
            if beside and not hw.reports:  # the arm stays watched: a poll between the chunks
                hw.worker.next_poll = min(hw.worker.next_poll, time.monotonic())
                hw.worker.maybe_poll()

    def send_moves(self, program: Program, lines: list[str], queued: bool) -> bool:
        """The program's MOVES, one at a time (one sent again after a checksum refusal must not
        overtake the next); False when refused behind a queued close that ended empty."""
        hw = self._hw
        sent_s, going = hw._mirror.moves_going(program, lines)
        first = program.first_index + program.moves.index(lines[0])
        for i, line in enumerate(going):
            try:
                hw.windowed.batch([line], window=1)
            except HardwareError as exc:
                if self.halted(program, exc, queued):
                    return False
                if not self.taken_anyway(exc, first + i if hw._mirror.ids else None):
                    raise
        hw._mirror.moves_taken(program, lines, sent_s)
        return True

    def halted(self, program: Program, exc: HardwareError, queued: bool) -> bool:
        """Whether `exc` is a queued MOVES refused behind a close that ended empty: then the
        program is dropped (the daemon drops it too)."""
        hw = self._hw
        if not (queued and isinstance(exc, ControllerRefused) and exc.refusal is wire.Refusal.QUEUE_HALTED):
            return False
        program.aborted = program.halted = True
        hw._report("queue_halted", level="info", refused="MOVES")
        return True

    def run(
        self,
        trajectory,
        arrival_tolerance_rad: float,
        program: Program,
        requested_s: float,
        queued: bool = False,
        stream: bool = False,
    ) -> None:
        hw = self._hw
        if program.uploading:  # asked for between the chunks of its own upload: once it is up
            program.run_when_uploaded = lambda: self.run(
                trajectory, arrival_tolerance_rad, program, requested_s, queued
            )
            return
        staged = program.points_ready
        if program.error is not None and not program.aborted and not hw.worker.recovering:
            # Its upload beside the last motion failed (the line noise); the arm is at rest now
            # (queued: the upload goes again, whole, beside the motion before it).
            hw.counts["upload_retries"] += 1
            hw._report("upload_retries", level="info", error=program.error)
            program.error, program.motions, program.moves, program.streamed = None, [], [], None
        band_line = None if queued else hw.idle_setup.band_for_run(arrival_tolerance_rad)  # an ARRIVAL still to go
        hw.idle_setup.prepared = False
        start = None
        if band_line is not None and staged:
            hw.windowed.batch([band_line])
        if not staged:
            # Streamed: from rest (the arm would wait for the whole upload), or queued behind
            # motions whose earliest end is known (the line may not be through by then).
            behind = queued and hw.streamed_start and hw.reports and hw._mirror.queue_free_s is not None
            start = (lambda line: self.send_moves(program, [line], queued)) if stream or behind else None
            self.send_points(
                trajectory, program, for_run=True, start=start, queued=queued, from_rest=stream, band=band_line
            )
        # Stopped (or faulted, or the link recovered) during the upload: the arm must not start,
        # and an upload error of the motion dropped is no one's fault to raise.
        if program.aborted or hw.worker.recovering:
            program.live_after_s = time.monotonic()  # the next polls tell that it is at rest
            hw._mirror.item_sent(program, hw.worker.urgent, ok=not program.halted)
            return
        if program.error is not None:
            hw._mirror.item_sent(program, hw.worker.urgent, ok=False)
            raise HardwareError(program.error)
        # Only once every point is up: the controller runs them back to back (with `start`, each
        # went behind its own points, or streamed before its last ones).
        started = program.live_after_s
        try:
            ok = start is not None or self.send_moves(program, program.moves, queued)
        except HardwareError:
            hw._mirror.item_sent(program, hw.worker.urgent, ok=False)
            raise
        if not ok:
            hw._mirror.item_sent(program, hw.worker.urgent, ok=False)
            return
        hw._mirror.item_sent(program, hw.worker.urgent)
        waited = (started or program.live_after_s) - requested_s
        if not queued:
            hw.upload_s = waited  # what the motion waited for the line
        self._count_upload(program, staged, queued, waited)

    def send_qgrip(self, grip: QueuedGrip) -> None:
        """A queued gripper step (QGRIP) after what is queued on the controller; with ids, an
        unanswered one is looked up (taken_anyway); refused behind a queued close that ended empty,
        it is dropped."""
        hw = self._hw
        ok = False
        try:
            if not grip.aborted:
                item = hw._mirror.grip_going(grip)
                try:
                    hw.command(_line(wire.qgrip(grip.close, item)))
                except HardwareError as exc:
                    if not self.taken_anyway(exc, item):
                        raise
                hw._mirror.grip_taken(grip)
            ok = True
        except HardwareError as exc:
            if not (isinstance(exc, ControllerRefused) and exc.refusal is wire.Refusal.QUEUE_HALTED):
                raise
            grip.aborted = True  # a queued close ended empty: the daemon drops it too
            hw._report("queue_halted", level="info", refused="QGRIP")
        finally:
            hw._mirror.item_sent(grip, hw.worker.urgent, ok)

    def taken_anyway(self, exc: HardwareError, item: int | None) -> bool:
        """A queued item's line got no answer (every copy's lost, `exc`): with ids, whether the
        controller took it all the same, from its MSTAT (the controller's report, never the
        host's guess); False also without ids, or for a refusal."""
        hw = self._hw
        if item is None or isinstance(exc, ControllerRefused) or hw.link.error:
            return False
        report = hw._mirror.note_stamps(item, hw.command(_line(wire.mstat(item))))
        taken = report is not None and report.state != "U"
        hw.counts["answers_recovered" if taken else "lines_lost"] += 1
        hw._report("queue_item_checked", level="info", item=item, state=report and report.state, error=str(exc))
        return taken

    def _count_upload(self, program: Program, staged: bool, queued: bool, waited: float) -> None:
        hw = self._hw
        hw.counts["uploads"] += 1
        hw.counts["queued_uploads"] += queued
        hw.counts["staged_uploads"] += staged
        hw.counts["streamed_starts"] += program.streamed is not None
        hw._reported.pop("uploaded", None)  # one event per motion, into the log and the record
        hw._report(
            "uploaded",
            level="info",
            count=hw.counts["uploads"],
            segments=len(program.motions),
            points=sum(len(m.points_rad) for m in program.motions),
            staged=staged,
            queued=queued,
            streamed=program.streamed,
            defined=program.defined,
            line_factor=round(hw.line_factor, 3),
            points_s=round(program.upload_s or 0.0, 3),
            waited_s=round(waited, 3),
        )
