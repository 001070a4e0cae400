"""The controller's queue as the host mirrors it (docs/mk2-protocol.md, "Chaining"): the programs
(a motion's segments, uploaded into a bank of vectors, each segment one MOVES on the queue) and
the queued gripper actions (QGRIP), in the order they went to the controller; the number of the
next item; the state and stamps (MSTAT) of the items the controller is past; and the earliest
the controller can be done with what is queued on it.

On numbered lines (docs/mk2-protocol.md, "Queue items with ids") the numbers are the host's: each
MOVES and QGRIP carries its item's id (`ID kk`), taken when the line goes out, so what the
controller runs is known by its id whether or not the line's answer came back, and an id's MSTAT
says whether the controller ever took it (a lost answer). Ids count on over CLRBUF (a P frame
after one names an item of this link, never one of a queue numbered again). Without numbered
lines the controller numbers its queue from 0 after CLRBUF by arrival, and the mirror counts the
MOVES and QGRIP it took, as before.

Plain state and the bookkeeping on it: the driver's worker sends the lines, this records what
they did."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mk2spec import protocol as wire
from mk2spec.spline import SplineMotion


@dataclass
class Program:
    bank: str = "A"  # vectors A1, A2, ... or B1, B2, ...: the next program uploads beside the running one
    motions: list[SplineMotion] = field(default_factory=list)
    moves: list[str] = field(default_factory=list)
    points_ready: bool = False
    upload_s: float | None = None
    error: str | None = None
    live_after_s: float | None = None  # P frames received after this answer the queued motions
    after_id: int | None = None  # the item queued before its first MOVES, since the last CLRBUF
    started_ns: int | None = None
    arrived_ns: int | None = None
    aborted: bool = False
    uploading: bool = False  # the worker is sending its points now
    run_when_uploaded: Callable[[], None] | None = None  # its run, asked for while its points were going up
    # On the controller's queue: the number of its first MOVES since the last CLRBUF, whether its
    # lines are out, and the items queued behind it, sent once they are (the controller runs its
    # queue in the order it came).
    first_index: int | None = None
    sent: bool = False
    then: list = field(default_factory=list)
    waited_s: float | None = None  # queued: how long the controller held it ready and idle (its stamps)
    streamed: int | None = None  # segments whose MOVES went before their last points (MOVES ... STREAM)
    defined: int = 0  # vectors its upload had to define (DIMP): none where they were defined while idle
    halted: bool = False  # its MOVES was refused behind a queued close that ended empty


@dataclass
class QueuedGrip:
    """A gripper action queued on the controller after the motions before it (QGRIP)."""

    close: bool
    index: int | None = None
    sent: bool = False
    aborted: bool = False
    then: list = field(default_factory=list)


class QueueMirror:
    def __init__(self) -> None:
        self.tail: Program | QueuedGrip | None = None  # the last item sent: what is queued next goes after it
        self.chain: dict[str, Program] = {}  # the motions queued and not yet followed, by key
        self.qgrips: list[QueuedGrip] = []
        self.stamps: dict[int, tuple[int, int, int]] = {}  # item -> MSTAT (started, arrived, finished) ms
        self.reports: dict[int, wire.ItemReport] = {}  # item -> its last MSTAT
        self.ids = False  # numbered lines: the host's ids on the queue's items
        self.asked: set[int] = set()  # items whose MSTAT was asked for
        self.asks: deque[int] = deque()  # items whose MSTAT is to go out
        self.cleared()
        self.cleared_t = 0.0  # the last CLRBUF's answer

    def reset(self, ids: bool) -> None:
        """A new controller (the link set up again): nothing queued, ids (numbered lines) or not."""
        self.ids = ids
        self.next_index = 0
        self.cleared()

    def cleared(self) -> None:
        """CLRBUF answered: the controller's queue is empty (without ids it numbers it from 0 again)."""
        if not self.ids:
            self.next_index = 0  # the next item's number
        self.last_id: int | None = None  # the last item taken since
        self.passed = self.next_index  # every item below this one is over and has its stamps
        self.queue_free_s: float | None = None  # host monotonic s: the earliest the queue can be done
        self.stamps.clear()
        self.reports.clear()
        self.asked.clear()
        self.asks.clear()
        self.cleared_t = time.monotonic()  # the P frames before this number the old queue

    def take_id(self) -> int:
        """With ids: the next item's, taken now (its line carries it, answered or not)."""
        item, self.next_index = self.next_index, self.next_index + 1
        return item

    def drop(self) -> None:
        """The controller dropped its queue (an abort, a halted queue, a new controller)."""
        for program in self.chain.values():
            program.aborted = True
        for grip in self.qgrips:
            grip.aborted = True
        self.chain.clear()
        self.qgrips = []
        self.tail = None

    def after_tail(self, item: Program | QueuedGrip, send: Callable[[], None], urgent: deque) -> None:
        """`send` goes after the last item queued (into `urgent` at once when that one is out)."""
        prev, self.tail = self.tail, item
        if prev is None or prev.sent:
            urgent.append(send)
        else:
            prev.then.append(send)

    def item_sent(self, item: Program | QueuedGrip, urgent: deque, ok: bool = True) -> None:
        """The item's lines are out (or it was dropped): what was queued behind it goes now. Not
        `ok` (refused, not sent): what waits behind it is dropped, never sent (a close must not
        run where a motion that did not go up would have taken the arm)."""
        if not ok:
            for other in (*self.chain.values(), *self.qgrips):
                if other is not item and not other.sent:
                    other.aborted = True
        item.sent = True
        urgent.extend(item.then)
        item.then = []

    def moves_going(self, program: Program, lines: list[str]) -> tuple[float, list[str]]:
        """MOVES of the program go out now: when, and the lines as they go (with ids, each with
        its item's, `ID kk`: the program's items are numbered from its first MOVES on)."""
        if program.first_index is None:
            program.first_index, program.after_id = self.next_index, self.last_id
        if not self.ids:
            return time.monotonic(), list(lines)
        out = []
        for line in lines:
            item = program.first_index + program.moves.index(line)
            self.next_index = max(self.next_index, item + 1)
            out.append(f"{line} ID {item & 0xFF:02X}")
        return time.monotonic(), out

    def moves_taken(self, program: Program, lines: list[str], sent_s: float) -> None:
        """The controller took the program's MOVES `lines`, sent from `sent_s` on."""
        if lines:  # each motion starts once its MOVES is in and what is before it is over
            first = program.moves.index(lines[0])
            durations_s = sum(m.duration_s for m in program.motions[first : first + len(lines)])
            self.queue_free_s = max(sent_s, self.queue_free_s or 0.0) + durations_s
            self.last_id = program.first_index + first + len(lines) - 1
        if not self.ids:
            self.next_index += len(lines)
        if program.live_after_s is None:
            program.live_after_s = time.monotonic()

    def grip_going(self, grip: QueuedGrip) -> int | None:
        """A QGRIP goes out now: with ids, its item's (taken now)."""
        if self.ids:
            grip.index = self.take_id()
            return grip.index
        return None

    def grip_taken(self, grip: QueuedGrip) -> None:
        if not self.ids:
            grip.index, self.next_index = self.next_index, self.next_index + 1
        self.last_id = grip.index

    def full_index(self, kk: int, program: Program | None) -> int:
        """A poll's kk (mod 256) as the number of the item near the ones queued."""
        base = program.first_index if program is not None and program.first_index is not None else self.passed
        return base + ((kk - base + 128) % 256) - 128

    def note_stamps(self, index: int, reply: list[str]) -> wire.ItemReport | None:
        """Item `index`'s report from an MSTAT answer; None when the answer names none of it (no
        MSTAT line of that item in it): then it is asked again at the next frame, never left asked
        and unanswered (the host would not read that item's end)."""
        for line in reply:
            got = wire.parse_mstat(line)
            if got is not None and got.item == index & 0xFF:
                self.stamps[index], self.reports[index] = got.stamps, got
                return got
        self.asked.discard(index)
        return None

    def unasked(self, items: list[int]) -> None:
        """Asks whose exchange failed before their answers were read: asked again at the next
        frame (an item left marked asked and unanswered is never asked again, and the host never
        reads that item's end)."""
        for k in items:
            self.asked.discard(k)

    def watch(self, current: int) -> bool:
        """Ask for the stamps of every item the controller is past, all at once (the worker sends
        them between, or along with, the upload's lines); True when one was asked for."""
        asked = False
        for k in range(self.passed, current):
            report = self.reports.get(k)
            if report is not None and report.final:
                continue  # over with all its stamps, dropped, or (ids) never taken
            if report is not None:  # asked before it was over (with ids: queued or running): again
                self.asked.discard(k)
                del self.reports[k], self.stamps[k]
            if k not in self.asked:
                self.asked.add(k)
                self.asks.append(k)
                asked = True
        while self.passed < current:
            report = self.reports.get(self.passed)
            if report is None or not report.final:
                break
            self.passed += 1
        return asked
