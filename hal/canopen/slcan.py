"""python-can's slcan interface, fitted for a real-time loop.

python-can frames and parses the SLCAN protocol; two of its habits cost a 250 Hz loop milliseconds
on a slow machine (measured: ~2 ms of tick work per cycle of six RPDOs and a SYNC): every frame is
its own serial write followed by a drain (tcdrain waits until the adapter has taken the bytes),
and the receive side reads the port one byte per system call. Here a cycle's frames go out in one
write (`batch()`) that never waits: what the port cannot take now waits for the next write, and a
backlog past `max_backlog_bytes` is an error (an adapter that takes nothing); the receive side
takes whatever has arrived in one read and hands python-can one line at a time, and a line that is
no frame is dropped and told rather than raised.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
import time

from can.exceptions import CanOperationError, error_check
from can.interfaces.slcan import slcanBus

_LINE_END = re.compile(rb"[\r\a]")


class SlcanBus(slcanBus):
    def __init__(self, *args, max_backlog_bytes: int = 4096, on_garbled=None, **kwargs):
        self._batch: bytearray | None = None
        self.on_garbled = on_garbled  # callable(line): a line from the adapter that is no frame
        self._rx = bytearray()
        self._tx = bytearray()  # bytes the port did not take yet (sent first, before anything new)
        # The loop's cycles and set-up's SDOs (another thread) both write: one at a time, or the
        # backlog is resized while the other's os.write holds it (BufferError, seen at set-up).
        self._tx_lock = threading.Lock()
        self.max_backlog_bytes = max_backlog_bytes
        super().__init__(*args, **kwargs)

    def _write(self, string: str) -> None:
        data = string.encode() + self.LINE_TERMINATOR
        if self._batch is not None:
            self._batch += data
        else:
            self._push(data)

    def _push(self, data: bytes) -> None:
        """Never waits: what the port does not take now waits in the backlog for the next write;
        a backlog past max_backlog_bytes is an adapter that takes nothing (a CanOperationError)."""
        with self._tx_lock:  # held for one non-blocking write
            self._tx += data
            with error_check("Could not write to serial device"):
                try:
                    n = os.write(self.serialPortOrig.fd, self._tx)
                except BlockingIOError:
                    n = 0
            del self._tx[:n]
            waiting = len(self._tx)
        if waiting > self.max_backlog_bytes:
            raise CanOperationError(f"the adapter takes no frames: {waiting} bytes waiting to be written")

    def _recv_internal(self, timeout):
        """python-can's parse, but a line it cannot read (a frame cut or two joined on the USB-serial
        line: it raised IndexError or ValueError, which killed or reset the receiver) is dropped
        and told, like a CAN frame with a bad CRC: the frames around it still count."""
        try:
            return super()._recv_internal(timeout)
        except (IndexError, ValueError) as exc:
            if self.on_garbled is not None:
                self.on_garbled(f"{exc}")
            return None, False

    @contextlib.contextmanager
    def batch(self):
        """Frames sent inside go out in one write at the end."""
        self._batch = bytearray()
        try:
            yield
        finally:
            data, self._batch = self._batch, None
            if data:
                self._push(bytes(data))

    def _read(self, timeout: float | None) -> str | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        port = self.serialPortOrig
        while True:
            m = _LINE_END.search(self._rx)
            if m is not None:
                line = bytes(self._rx[: m.end()])
                del self._rx[: m.end()]
                return line.decode("ascii", "replace")
            with error_check("Could not read from serial device"):
                data = port.read(max(1, port.in_waiting))  # blocks up to the port's timeout for the first byte
            if data:
                self._rx += data
            elif deadline is not None and time.monotonic() >= deadline:
                return None
