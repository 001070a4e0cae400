"""Requests the tick answers (accept a motion, a gripper action, a reset), and the gripper actions'
ends: each goes down the real-time link with an id, and the server thread that sent it waits for
the event carrying that id (realtime_tools' way: the tick never waits, the requester does)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from daemon.runtime.state import RequestError


class TickRequests:
    def __init__(self, send: Callable[[Any], None]) -> None:
        self._send = send  # puts a command on the link; RequestError when there is none
        self._lock = threading.Lock()
        self._waiting: dict[int, tuple[threading.Event, dict]] = {}
        self._next = 1

    def ask(self, make: Callable[[int], Any], timeout_s: float, what: str) -> dict:
        """Send `make(request_id)` and wait for its answer's fields; RequestError `timeout` naming
        `what` the loop did not do."""
        with self._lock:
            request_id = self._next
            self._next += 1
            done, reply = threading.Event(), {}
            self._waiting[request_id] = (done, reply)
        try:
            self._send(make(request_id))
            if not done.wait(timeout_s):
                raise RequestError(
                    "timeout", f"the real-time loop did not {what} within {timeout_s:.1f} s (is it running?)"
                )
        finally:
            with self._lock:
                self._waiting.pop(request_id, None)
        return reply

    def answer(self, request_id: int, fields: dict) -> None:
        """The tick's answer (on the link's pump thread): wakes its requester, if it still waits."""
        with self._lock:
            waiter = self._waiting.get(request_id)
        if waiter is not None:
            waiter[1].update(fields)
            waiter[0].set()


class GripEndings:
    """How each accepted gripper action ended (the tick's grip_end: holding | empty | open | fault
    | timeout | dropped, duration_s), by its request id, until its requester takes it."""

    def __init__(self) -> None:
        self._ended_cv = threading.Condition()
        self._ended: dict[int, dict] = {}

    def end(self, request_id: int, fields: dict) -> None:
        with self._ended_cv:
            self._ended[request_id] = dict(fields)
            self._ended_cv.notify_all()

    def wait(self, request_id: int, action: str, timeout_s: float) -> dict:
        """The end of that request; RequestError `timeout` naming the action."""
        with self._ended_cv:
            if not self._ended_cv.wait_for(lambda: request_id in self._ended, timeout_s):
                raise RequestError("timeout", f"the gripper's {action} did not end within {timeout_s:.1f} s")
            return self._ended.pop(request_id)
