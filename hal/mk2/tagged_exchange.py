"""Commands and their replies on numbered lines (mk2spec.tagged): every line goes out with its
number, and a reply belongs to the line its number names, never to the one its order suggests.

- A reply whose number is not among the lines in flight (one that timed out and was answered
  late, a duplicate, one the noise renumbered) is discarded and counted, never paired.
- No whole reply to a line (none within the link's reply time, its prompt counts more reply
  lines than came with a good checksum, or a line sent after it was answered first): it goes out
  again with the same number, until the command's timeout is spent since its first sending, and
  RESENDS times at least. The
  controller answers a line it has already answered with the reply it gave, so a line sent
  again is never applied twice; a line it never received runs now.
- A line refused for its checksum was not executed: it goes out again at once, with the same
  number (an earlier copy of it may have run: then it is answered from the log), CHECKSUM_RETRIES
  times at most.

Lines may run in another order than they were sent only where one was sent again (a point whose
first copy was lost runs after the next): the callers send order-dependent lines (MOVES, DIMP) one
at a time, as on unnumbered lines.
"""

from __future__ import annotations

import math
import queue
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.base import HardwareError
from hal.mk2.errors import ControllerRefused
from hal.process_stalls import get_across_stalls
from mk2spec import protocol as wire
from mk2spec.tagged import TAG_BYTES, Tagged, tag_line

if TYPE_CHECKING:
    from hal.mk2.driver import Mk2SerialHardware

# A line refused for its checksum was not executed: send it again, this often. At 5% of lines
# corrupted on the way up (the program soak's noise) 4 refusals in a row come once in 160,000
# lines, a few times in a 1000-cycle soak; 8 in a row once in 4e10.
CHECKSUM_RETRIES = 7
ANSWER_BYTES = 10  # `#ss .*HH` CR LF: a Done. alone
RESENDS = 3  # a line whose answer did not come whole (a timeout, a reply line garbled): again, at least this often


@dataclass
class _Pending:
    index: int  # the command's
    error: wire.ErrorLine | None = None  # its first *** line
    lines: int = 0  # reply lines heard (each with a good checksum)
    resends: int = 0
    sent: int = 0  # the exchange's count of lines sent, at this one's last sending
    first_s: float | None = None  # when it first went out (the exchange's clock)


def exchange_tagged(
    hw: Mk2SerialHardware,
    commands: list[str],
    window: int,
    timeout_s: float,
    stop_when=None,
    prompt_times=None,
    answered=None,
) -> list[list[str] | None]:
    """Mk2SerialHardware._exchange's contract (its docstring), on numbered lines."""
    return _Exchange(hw, commands, prompt_times, answered).run(window, timeout_s, stop_when)


class _Exchange:
    def __init__(self, hw: Mk2SerialHardware, commands: list[str], prompt_times, answered):
        self.hw, self.commands = hw, commands
        self.prompt_times, self.answered = prompt_times, answered
        self.replies: list[list[str] | None] = [[] for _ in commands]
        self.todo = list(range(len(commands)))[::-1]  # a stack: the next to send last
        self.in_flight: dict[int, _Pending] = {}  # by number
        self.checksum_retries = Counter()
        self.refused = None  # the first ControllerRefused
        self.resends = RESENDS
        self.timeout_s = 0.0
        self.sends = 0
        self.clock = getattr(hw, "monotonic", time.monotonic)  # a simulated line's clock, in tests

    def _send(self, seq: int, p: _Pending) -> None:
        self.sends += 1
        p.sent = self.sends
        if p.first_s is None:
            p.first_s = self.clock()
        self.hw._send(tag_line(seq, self.commands[p.index]))

    def run(self, window: int, timeout_s: float, stop_when) -> list[list[str] | None]:
        # A lost answer is asked for again after the link's reply time, not after the command's
        # whole patience: a host silent for that (2 s at set-up) starved the polls and the
        # controller's reports, a lost link (the program soak). Sending again is harmless (the
        # controller answers a line it ran from its log), so the patience is spent in resends.
        wait_s = min(timeout_s, max(getattr(self.hw, "reply_timeout_s", timeout_s), 0.05) + self._wire_s())
        self.resends = max(RESENDS, math.ceil(timeout_s / wait_s - 1e-9) - 1)
        self.timeout_s = timeout_s
        while self.todo or self.in_flight:
            if self.todo and (self.refused is not None or (stop_when is not None and stop_when())):
                for i in self.todo:
                    self.replies[i] = None
                self.todo.clear()
            if not self.todo and not self.in_flight:
                break
            while self.todo and len(self.in_flight) < window:
                i = self.todo.pop()
                seq = self.hw.next_line_number()
                self.replies[i] = []
                self.in_flight[seq] = _Pending(i)
                self._send(seq, self.in_flight[seq])
            try:
                msg = get_across_stalls(self.hw._lines, wait_s)
            except queue.Empty:
                self._timed_out(wait_s)
                continue
            self._heard(msg)
        if self.refused is not None:
            raise self.refused
        return self.replies

    def _wire_s(self) -> float:
        """What the line itself takes before an answer can be heard: the longest line up, its
        answer down, and a P frame the controller may send ahead of it (at 9600 baud 47 + 10 +
        71 ms: more than the 0.1 s reply time, so with that alone every window at 9600 baud was
        sent again for nothing, 274 resends in 3 clean cycles)."""
        baud = getattr(self.hw, "baud", None)
        if not baud:
            return 0.0
        longest = max((len(c) for c in self.commands), default=0) + TAG_BYTES + 2
        return 10.0 * (longest + ANSWER_BYTES) / baud + getattr(self.hw, "frame_s", 0.0)

    def _again(self, seq: int, p: _Pending, why: str) -> None:
        """The line once more with its number: the controller answers from its log if it ran.
        Given up once it went RESENDS times more and the command's timeout is spent: a line
        sent again at once, each time a later one was answered first, spent a count of 3 in a
        fraction of its timeout (5% of frames garbled, 2% lost both ways: once in a cycle's ~300
        lines; bench.noisy_cycles)."""
        if p.resends >= self.resends and self.clock() - p.first_s >= self.timeout_s:
            raise HardwareError(f"mk2: no whole reply to {self.commands[p.index]!r} ({why}, {p.resends} times)")
        p.resends += 1
        self.hw.counts["line_resends"] += 1
        self.hw._report("line_resends", command=self.commands[p.index], why=why)
        self._send_afresh(seq, p)

    def _send_afresh(self, seq: int, p: _Pending) -> None:
        """The line once more, with its number, its earlier copies' answer forgotten."""
        p.error, p.lines, self.replies[p.index] = None, 0, []
        self._send(seq, p)

    def _timed_out(self, timeout_s: float) -> None:
        self.hw.counts["timeouts"] += 1
        if self.refused is not None:  # lines behind a refused one: their answers no longer matter
            raise self.refused from None
        for seq, p in list(self.in_flight.items()):
            self._again(seq, p, f"no reply within {timeout_s:.1f} s")

    def _heard(self, msg) -> None:
        counts = self.hw.counts
        if not isinstance(msg, Tagged):
            if not isinstance(msg, wire.Garbled):
                counts["replies_untagged"] += 1  # an answer of no numbered line: never paired
            return
        p = self.in_flight.get(msg.seq)
        if p is None:
            counts["replies_discarded"] += 1  # late, repeated or renumbered: never paired
            return
        inner = msg.msg
        if not isinstance(inner, wire.Prompt):
            p.lines += 1
            if isinstance(inner, wire.ErrorLine):
                p.error = p.error or inner
            else:
                self.replies[p.index].append("Done." if isinstance(inner, wire.Done) else inner.text)
        elif msg.count != p.lines:  # a reply line lost or garbled on the way: not the whole answer
            counts["replies_incomplete"] += 1
            self._again(msg.seq, p, f"{p.lines} of its {msg.count} reply lines")
        elif self._checksum_refused(p):
            # Noise on the way up: this copy was not executed, so again, with the same number:
            # an earlier copy may have run (its answer lost), and then the controller answers
            # from its log instead of running it twice. With a new number it ran twice: a
            # streamed motion's point set again was refused IN USE BY A RUNNING MOTION
            # (bench.noisy_cycles), a QGRIP would have queued two.
            self.checksum_retries[p.index] += 1
            counts["checksum_retries"] += 1
            self.hw._report("checksum_retries", command=self.commands[p.index])
            self._send_afresh(msg.seq, p)
        else:
            del self.in_flight[msg.seq]
            if msg.done:
                self.replies[p.index].append("Done.")
            # The controller answers lines in the order they reach it: one sent before this line
            # and still unanswered had its answer lost (or was lost itself). Again now, not after
            # the reply time: a window held by a lost answer starved a streamed start's points.
            for seq, q in list(self.in_flight.items()):
                if q.sent < p.sent:
                    self._again(seq, q, "a later line was answered first")
            self._answered(p)

    def _checksum_refused(self, p: _Pending) -> bool:
        """The whole answer is `*** BAD CHECKSUM`, and the line has retries left."""
        error = p.error
        noise = error is not None and error.refusal is wire.Refusal.BAD_CHECKSUM
        return noise and self.checksum_retries[p.index] < CHECKSUM_RETRIES

    def _answered(self, p: _Pending) -> None:
        i, error = p.index, p.error
        if self.prompt_times is not None:
            self.prompt_times.append(time.monotonic())
        if error is not None:
            msg = f"mk2: {self.commands[i]!r} refused: *** {error.text}"
            self.refused = self.refused or ControllerRefused(msg, error.refusal)
        elif self.answered is not None and self.commands[i] in self.answered:
            self.answered[self.commands[i]]()
