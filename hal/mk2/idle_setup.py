"""What the program driver tells the controller while the arm is at rest and the line idle, so
that the next motion has less to send before it starts: the queue cleared with the arrival band
(CLRBUF, ARRIVAL), the first vectors of the next banks defined with point 1 where the arm rests,
and, before any upload was measured, the line's rate measured on a scratch vector.

Each step stops for a run or a stop asked for meanwhile (the worker's urgent items), and a
failure only leaves the step to the next run, which sends what it needs itself."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hal.base import HardwareError
from hal.mk2.line_rate import SAMPLE_LINES
from hal.mk2.upload import VECTOR_POINTS
from hal.mk2.upload import line as _line
from hal.mk2.uploader import UPLOAD_WINDOW
from mk2spec import protocol as wire

if TYPE_CHECKING:
    from hal.mk2.program import Mk2ProgramHardware

IDLE_VECTORS = 2  # vectors of a bank defined while idle (a motion's first segments)
SCRATCH_VECTOR = "Z1"  # the points that measure the line (IdleSetup.measure_line)


class IdleSetup:
    def __init__(self, hw: Mk2ProgramHardware) -> None:
        self._hw = hw
        self.prepared = False  # CLRBUF and ARRIVAL sent since the last MOVES (prepare)
        self.band = ""  # the last ARRIVAL line sent
        self.expected_band = ""  # the one the daemon said its motions will end in (sent while idle)

    def turn(self) -> None:
        """The worker's idle turn: the next step still to do, one per turn."""
        if not self.prepared:
            self.prepare()
        elif self.band_stale():
            self.send_expected_band()
        elif self._hw.windowed.rate.measured:
            return
        self.measure_line()  # at once when measured (or nothing to measure with)

    def band_stale(self) -> bool:
        return bool(self.expected_band) and self.band != self.expected_band

    def band_line(self, arrival_tolerance_rad: float) -> str:
        """ARRIVAL with the band in counts per axis."""
        counts = np.ceil(arrival_tolerance_rad / self._hw.profile.rad_per_count)
        return "ARRIVAL " + " ".join(str(int(b)) for b in counts)

    def expect(self, arrival_tolerance_rad: float) -> bool:
        """The band the daemon's motions will end in; whether it changed (then the worker sends it
        next, alone, while idle; a run asked for first sends its own)."""
        band = self.band_line(arrival_tolerance_rad)
        changed = band != self.expected_band
        self.expected_band = band
        return changed

    def clear_queue(self) -> None:
        """CLRBUF and the arrival band: the controller numbers its queue from 0 again."""
        hw = self._hw
        hw.windowed.batch(["CLRBUF"] + ([self.band] if self.band else []))
        hw._mirror.cleared()

    def band_for_run(self, arrival_tolerance_rad: float) -> str | None:
        """A run from rest: CLRBUF (with the band) where the idle set-up has not sent it; the
        ARRIVAL still to go with the run's points where it was sent with another band."""
        band = self.band_line(arrival_tolerance_rad)
        if not self.prepared:
            self.band = band
            self.clear_queue()
        elif band != self.band:
            # Cleared while the line was idle, but with another band (none before the first run):
            # the ARRIVAL alone goes, among the points (it is read when a motion ends).
            self.band = band
            return band
        return None

    def send_expected_band(self) -> None:
        """Idle and cleared, with another band than the daemon now expects (none, when the idle
        set-up ran before the daemon said it): the ARRIVAL alone (a line measurement under way
        stops for it, and goes again after). Not while anything runs or is queued: the controller
        reads the band when a motion ends; a run sends its own."""
        hw = self._hw
        if not (hw._idle and self.prepared and self.band_stale() and not hw._mirror.chain):
            return
        try:
            hw.command(self.expected_band)
            self.band = self.expected_band
        except HardwareError:
            self.prepared = False  # the next idle turn clears and sends it again

    def prepare(self) -> None:
        """The next motion's CLRBUF and ARRIVAL now (the band the daemon said to expect, before
        its first run), and the first vectors of the banks the next motions take defined, their
        point 1 set to where the arm rests, so that the cycle's first motion has only the rest of
        its points and its MOVES to send (each of those was a round trip of the line before its
        first point: 0.1 and 0.08 s at 9600 baud; the ARRIVAL and point 1, 0.07 s of line)."""
        try:
            if self.expected_band:
                self.band = self.expected_band
            self.clear_queue()
            self.prepared = True
            self._define_ahead()
        except HardwareError:
            pass  # the next run sends them itself

    def _define_ahead(self) -> None:
        """DIMP the first IDLE_VECTORS vectors of the next two free banks (VECTOR_POINTS points
        each) and set point 1 of each bank's first vector to where the arm rests, one line at a
        time, stopping for a run asked for meanwhile."""
        hw = self._hw
        rest = self.rest_counts()
        for bank in hw._free_banks()[:2]:
            for k in range(1, IDLE_VECTORS + 1):
                name = f"{bank}{k}"
                if hw.worker.urgent or hw.worker.recovering:
                    return
                if hw.banks.points.get(name, 0) >= VECTOR_POINTS:
                    continue
                hw.command(_line(wire.dimp(name, VECTOR_POINTS)))
                hw.banks.defined(name, VECTOR_POINTS)
            name = f"{bank}1"
            if rest is None or hw.banks.preset.get(name) == rest or hw.worker.urgent or hw.worker.recovering:
                continue
            hw.command(_line(wire.setpv(name, 1, rest)))
            hw.banks.preset[name] = rest

    def rest_counts(self) -> tuple[int, ...] | None:
        """Where the next motion from rest starts, as the daemon will plan it: the last motion's
        goal when it ended there (the daemon holds the goal), else where the arm is."""
        hw = self._hw
        program = hw._program
        if program is not None and program.motions and program.points_ready and not program.aborted:
            last = program.motions[-1].points_rad[-1] / hw.profile.rad_per_count
            return tuple(int(c) for c in np.rint(last))
        ps = hw._pstate
        return None if ps is None else tuple(int(c) for c in ps.counts)

    def measure_line(self) -> None:
        """Before any upload was measured: SAMPLE_LINES points of where the arm is into a scratch
        vector, so that the first streamed start plans with the line as it is."""
        hw = self._hw
        ps = hw._pstate
        if hw.windowed.rate.measured or ps is None or hw.link.port is None or hw.link.error:
            return
        try:
            if hw.banks.points.get(SCRATCH_VECTOR, 0) < SAMPLE_LINES:
                hw.command(_line(wire.dimp(SCRATCH_VECTOR, SAMPLE_LINES)))
                hw.banks.defined(SCRATCH_VECTOR, SAMPLE_LINES)
            lines = [_line(wire.setpv(SCRATCH_VECTOR, i + 1, ps.counts)) for i in range(SAMPLE_LINES)]
            prompts: list[float] = []
            with hw._command_lock:
                hw._exchange(
                    lines,
                    UPLOAD_WINDOW,
                    stop_when=lambda: bool(hw.worker.urgent) or self.band_stale(),
                    prompt_times=prompts,
                )
            hw.windowed.note_rate(lines, prompts)
        except HardwareError:
            pass  # the first streamed start plans with line_rate.UNMEASURED_FACTOR
