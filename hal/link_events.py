"""What every link backend (the MK2's serial line, a CAN bus) does beside its protocol: count its
anomalies, tell the supervisor about them at most once a second per kind, and run its reader
threads real-time when permitted."""

from __future__ import annotations

import os
import time
from collections import Counter


class LinkEvents:
    """A mixin: `counts` (what happened, by kind), `on_event` (the supervisor's callable(event,
    level=..., **fields)), `_report` and `_realtime` for the backend's threads."""

    reader_priority = 49

    def _init_link_events(self) -> None:
        self.counts = Counter()
        self.on_event = None
        self._reported: dict[str, float] = {}

    def _report(self, event: str, level: str = "warning", **fields) -> None:
        """Tell the supervisor, at most once a second per kind of event (with the running count)."""
        now = time.monotonic()
        if self.on_event is not None and now - self._reported.get(event, -1e9) >= 1.0:
            self._reported[event] = now
            try:
                self.on_event(
                    event if event.startswith("link_") else f"link_{event}",
                    level=level,
                    **{"count": self.counts.get(event, 0), **fields},
                )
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
