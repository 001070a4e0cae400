"""systemd's notify protocol (sd_notify(3)), spoken directly: datagrams to $NOTIFY_SOCKET.

    READY=1        once the HAL is active and the real-time loop runs
    WATCHDOG=1     from the loop's own ticks, every WATCHDOG_USEC / 2: a stalled loop stops them
    STATUS=...     the supervisor's state
    STOPPING=1     when shutting down

Without $NOTIFY_SOCKET (not under systemd) every call is a no-op. A name starting with "@" is in
the abstract namespace. Sends never block: a full socket drops the message (systemd would then
see a missed watchdog ping, which is the truth).
"""

from __future__ import annotations

import os
import socket
import threading


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        self.address = env.get("NOTIFY_SOCKET") or None
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        watchdog_ok = usec and usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid()))
        self.watchdog_interval_ns = int(usec) * 1000 // 2 if watchdog_ok else 0
        self._next_ping_ns = 0
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self.sent: list[str] = []  # the last messages, for status and tests
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
            if self.address.startswith("@"):
                self._target = "\0" + self.address[1:]
            else:
                self._target = self.address

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, *fields: str) -> bool:
        if self._sock is None:
            return False
        message = "\n".join(fields)
        try:
            with self._lock:
                self._sock.sendto(message.encode(), self._target)
            self.sent = (self.sent + [message])[-20:]
            return True
        except (BlockingIOError, ConnectionRefusedError, FileNotFoundError, OSError):
            return False

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def stopping(self) -> None:
        self.send("STOPPING=1", "STATUS=stopping")

    def loop_alive(self, now_ns: int) -> None:
        """Called for every tick sample that reaches pickd: a ping when one is due."""
        if self.watchdog_interval_ns and now_ns >= self._next_ping_ns:
            self._next_ping_ns = now_ns + self.watchdog_interval_ns
            self.send("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
