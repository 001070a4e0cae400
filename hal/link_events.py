"""What every link backend (the MK2's serial line, a CAN bus) does beside its protocol: count its
anomalies, tell the supervisor about them at most once a second per kind, and run its reader
threads real-time when permitted. What happens before the supervisor listens (during `activate`,
which runs before the real-time controller exists) is held and told when it starts to listen."""

from __future__ import annotations

import os
import time
from collections import Counter, deque

HELD_EVENTS = 64  # reported before anyone listened: the first ones kept, the rest counted


class LinkEvents:
    """A mixin: `counts` (what happened, by kind), `on_event` (the supervisor's callable(event,
    level=..., **fields)), `_report` and `_realtime` for the backend's threads."""

    reader_priority = 49

    def _init_link_events(self) -> None:
        self.counts = Counter()
        self._on_event = None
        self._held: deque = deque()
        self._reported: dict[str, float] = {}

    @property
    def on_event(self):
        return self._on_event

    @on_event.setter
    def on_event(self, listener) -> None:
        """Set by the real-time side once it exists: the events held until then go to it first."""
        self._on_event = listener
        while listener is not None and self._held:
            event, level, fields = self._held.popleft()
            self._tell(listener, event, level, fields)

    def _report(self, event: str, level: str = "warning", **fields) -> None:
        """Tell the supervisor, at most once a second per kind of event (with the running count)."""
        now = time.monotonic()
        if now - self._reported.get(event, -1e9) < 1.0:
            return
        self._reported[event] = now
        fields = {"count": self.counts.get(event, 0), **fields}
        listener = self._on_event
        if listener is not None:
            self._tell(listener, event, level, fields)
        elif len(self._held) < HELD_EVENTS:
            self._held.append((event, level, fields))
        else:
            self.counts["events_not_held"] += 1

    def _tell(self, listener, event: str, level: str, fields: dict) -> None:
        try:
            listener(event if event.startswith("link_") else f"link_{event}", level=level, **fields)
        except Exception:  # noqa: BLE001 - a reporting failure must not kill the reader thread
            self.counts["report_failures"] += 1

    def _realtime(self) -> None:
        """The link's threads are part of the control path (states, timeouts, polls): real-time
        like the loop when permitted (root, CAP_SYS_NICE or the unit's LimitRTPRIO), else normal."""
        if self.reader_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.reader_priority))
            except (PermissionError, OSError):
                pass
