"""The controller's position vectors as the host knows them (program mode, docs/mk2-protocol.md):
which vectors it has defined and their size, which point 1s were set ahead while idle, and the
banks of vectors (A1, A2, ... B1, ...) the running, staged and queued motions take.

A bank holds one motion's segments; the running program's and up to seven staged ahead of it
(at 9600 baud a motion's points take about as long to send as the motion takes to run, so the
line keeps uploading the motions to come while the arm runs)."""

from __future__ import annotations

from collections.abc import Iterable

from hal.base import HardwareError
from hal.mk2.queue_mirror import Program

STAGE_BANKS = "ABCDEFGH"


class VectorBanks:
    def __init__(self) -> None:
        self.points: dict[str, int] = {}  # vectors the controller has (DIMP), and their size
        # Vectors whose point 1 was set while idle to where the next motion from rest starts (and
        # not used or redefined since): that motion need not send it.
        self.preset: dict[str, tuple[int, ...]] = {}
        self.staged: dict[str, Program] = {}  # plan key -> its points, uploaded ahead of its run
        self._last: dict[str, Program] = {}  # bank -> the program that uploaded into it last

    def forget(self) -> None:
        """A new controller: it has no vectors, and nothing is staged on it."""
        self.points.clear()
        self.preset.clear()
        self.staged = {}
        self._last.clear()

    def usable(self, program: Program) -> dict[str, int]:
        """The vectors (and sizes) an upload of `program` into its bank may use as they are. Not
        those where the bank's last program left points its MOVES never took (dropped, its upload
        failed): a streamed MOVES takes the points set since the vector's last MOVES, so it would
        run into those. The upload defines them again (DIMP clears a vector's points;
        docs/reliability.md)."""
        prev, self._last[program.bank] = self._last.get(program.bank), program
        if prev is None or prev is program or not (prev.aborted or prev.error or prev.live_after_s is None):
            return dict(self.points)
        left = {f"{program.bank}{k + 1}" for k in range(len(prev.motions))}
        return {name: n for name, n in self.points.items() if name not in left}

    def defined(self, name: str, points: int) -> None:
        """`name` defined (DIMP) with `points` points: none of them set."""
        self.points[name] = points
        self.preset.pop(name, None)

    def free(self, in_use: Iterable[Program | None]) -> list[str]:
        """The banks neither a program in `in_use` (the running or last one, the queued ones) nor a
        staged one uses."""
        used = {p.bank for p in (*self.staged.values(), *in_use) if p is not None}
        return [b for b in STAGE_BANKS if b not in used]

    def take(self, in_use: Iterable[Program | None]) -> str:
        """A free bank; with every bank taken, the oldest staged program is dropped for it."""
        in_use = tuple(in_use)
        while True:
            free = self.free(in_use)
            if free:
                return free[0]
            if not self.staged:
                raise HardwareError(f"mk2: every bank of vectors ({STAGE_BANKS}) holds a motion queued to run")
            oldest = next(iter(self.staged))
            self.staged.pop(oldest).aborted = True

    def take_staged(self, key: str | None) -> Program | None:
        """The program staged for `key`, taken off the staged ones; those staged before it will
        not run now (a fruit skipped, a plan made again): dropped, their banks back. Those staged
        after it stay."""
        if key not in self.staged:
            return None
        for other in list(self.staged):
            if other == key:
                break
            self.staged.pop(other).aborted = True
        return self.staged.pop(key)
