"""Program mode's watch on the controller: does it still speak, and can the host still read what
the arm does? Both are protective stops when they fail (the HAL raises at the next read).

- A lost link: nothing from the controller (a state, a garbled state, a reply to a command) for
  the reply timeout on top of SILENT_PERIODS poll periods and a frame's time on the wire. Two
  periods tripped on three reports in a row lost or garbled at 5% + 2% line noise (about one
  cycle in 25, issue #30's campaign); a garbled report is the controller speaking, and four
  frames in a row lost at 2% is ~1e-7 a frame.
- No readable state (with the controller reporting on its own): the same on top of
  UNREAD_PERIODS periods; seven reports in a row garbled or lost at 7% is ~1e-8 a frame. The
  following-error check is blind for at most this long.

Time this process stood still (hal/process_stalls.py) is no silence of the controller's: both
count from the stall's end."""

from __future__ import annotations

import time
from collections import Counter

from hal.base import HardwareError
from hal.process_stalls import STOOD_STILL_S, ProcessStalls

SILENT_PERIODS = 3
UNREAD_PERIODS = 6


class ControllerLiveness:
    def __init__(self, reply_timeout_s: float, poll_hz: float, frame_s: float, reports: bool) -> None:
        self.silent_s = reply_timeout_s + SILENT_PERIODS / poll_hz + frame_s
        self.unread_s = reply_timeout_s + UNREAD_PERIODS / poll_hz + frame_s if reports else None
        self.state_t = 0.0  # the last readable state's arrival
        self.heard_t = 0.0  # the last line of any other kind: a reply, a garbled state
        self._stalls = ProcessStalls(STOOD_STILL_S)

    def read_state(self, t: float) -> None:
        self.state_t = t

    def heard(self, t: float | None = None) -> None:
        self.heard_t = time.monotonic() if t is None else t

    def check(self, now: float, counts: Counter) -> None:
        """At every read: a HardwareError naming the silence and its limit."""
        if self._stalls.read(now):  # this process stood still (its poller too)
            counts["host_stalls"] += 1
        since = self._stalls.since
        silent = now - max(self.state_t, self.heard_t, since)
        if silent > self.silent_s:
            counts["timeouts"] += 1
            raise HardwareError(f"mk2: no answer to polls for {silent:.3f} s (timeout {self.silent_s:.3f} s)")
        unread = now - max(self.state_t, since)
        if self.unread_s is not None and unread > self.unread_s:
            counts["timeouts"] += 1
            raise HardwareError(
                f"mk2: no readable state for {unread:.3f} s (limit {self.unread_s:.3f} s); "
                "the controller speaks, the line garbles its reports"
            )
