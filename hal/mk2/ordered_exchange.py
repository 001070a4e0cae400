"""Commands and their replies on unnumbered lines (line version 1, the MK2's own): replies come
in the order the lines went out, so each pairs with its line by that order. A reply that comes
after its line timed out pairs with the next line: the weakness numbered lines
(hal.mk2.tagged_exchange, issue #30) remove; this stays for controllers without them."""

from __future__ import annotations

import queue
import time
from collections import Counter, deque
from typing import TYPE_CHECKING

from hal.base import HardwareError
from hal.mk2.errors import ControllerRefused
from hal.process_stalls import get_across_stalls
from mk2spec import protocol as wire

if TYPE_CHECKING:
    from hal.mk2.driver import Mk2SerialHardware

CHECKSUM_RETRIES = 3  # a command refused for its checksum was not executed: send it again, this often


def exchange_ordered(
    hw: Mk2SerialHardware,
    commands: list[str],
    window: int,
    timeout_s: float,
    stop_when=None,
    prompt_times=None,
    answered=None,
) -> list[list[str] | None]:
    """Mk2SerialHardware._exchange's contract (its docstring), on lines paired by their order."""
    replies: list[list[str] | None] = [[] for _ in commands]
    todo, in_flight = deque(range(len(commands))), deque()  # in flight: [index, first *** error]
    retries = Counter()
    refused: ControllerRefused | None = None
    while todo or in_flight:
        if todo and (refused is not None or (stop_when is not None and stop_when())):
            for i in todo:  # none goes out after a refusal, or once asked to stop
                replies[i] = None
            todo.clear()
            if not in_flight:
                break
        while todo and len(in_flight) < window:
            i = todo.popleft()
            hw._send(wire.with_checksum(commands[i]))
            replies[i] = []
            in_flight.append([i, None])
        try:
            msg = get_across_stalls(hw._lines, timeout_s)
        except queue.Empty:
            hw.counts["timeouts"] += 1
            hw._late_replies = len(in_flight)
            if refused is not None:  # a line joined to the refused one owes no answer of its own
                raise refused from None
            late = commands[in_flight[0][0]]
            raise HardwareError(f"mk2: no reply to {late!r} within {timeout_s:.1f} s") from None
        head = in_flight[0]
        if isinstance(msg, wire.ErrorLine):
            head[1] = head[1] or msg
        elif isinstance(msg, wire.Prompt):
            i, error = in_flight.popleft()
            if prompt_times is not None:
                prompt_times.append(time.monotonic())
            refusal = _answered(hw, commands[i], error, retries, i, todo, answered)
            refused = refused or refusal
        elif isinstance(msg, wire.Text) and msg.text == commands[head[0]]:
            continue  # an echo
        elif isinstance(msg, (wire.Done, wire.Text)):
            replies[head[0]].append("Done." if isinstance(msg, wire.Done) else msg.text)
    if refused is not None:
        raise refused
    return replies


def _answered(hw, command: str, error, retries: Counter, i: int, todo: deque, answered) -> ControllerRefused | None:
    """Line i's answer is complete (its prompt came). Refused for its checksum (noise on the way
    up, or noise that took the '*' off the line): never executed, so it goes out again, at most
    CHECKSUM_RETRIES times. Any other refusal: the ControllerRefused to raise. Taken: its
    `answered` callable, if it has one."""
    retry = error is not None and error.refusal in (wire.Refusal.BAD_CHECKSUM, wire.Refusal.CHECKSUM_REQUIRED)
    if retry and retries[i] < CHECKSUM_RETRIES:
        retries[i] += 1
        hw.counts["checksum_retries"] += 1
        hw._report("checksum_retries", command=command)
        todo.appendleft(i)
        return None
    if error is not None:
        return ControllerRefused(f"mk2: {command!r} refused: *** {error.text}", error.refusal)
    if answered is not None and command in answered:
        answered[command]()
    return None
