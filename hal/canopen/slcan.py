"""python-can's slcan interface, fitted for a real-time loop.

python-can frames and parses the SLCAN protocol; two of its habits cost a 250 Hz loop milliseconds
on a slow machine (measured: ~2 ms of tick work per cycle of six RPDOs and a SYNC): every frame is
its own serial write followed by a drain (tcdrain waits until the adapter has taken the bytes),
and the receive side reads the port one byte per system call. Here a cycle's frames go out in one
write (`batch()`), no write waits for the drain, a write that cannot complete within
`write_timeout_s` is an error (the loop never blocks on a hung adapter), and the receive side
takes whatever has arrived in one read and hands python-can one line at a time.
"""

from __future__ import annotations

import contextlib
import re
import time

from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

_LINE_END = re.compile(rb"[\r\a]")


class SlcanBus(slcanBus):
    def __init__(self, *args, write_timeout_s: float = 0.005, **kwargs):
        self._batch: bytearray | None = None
        self._rx = bytearray()
        self.write_timeout_s = write_timeout_s
        super().__init__(*args, **kwargs)
        self.serialPortOrig.write_timeout = write_timeout_s

    def _write(self, string: str) -> None:
        data = string.encode() + self.LINE_TERMINATOR
        if self._batch is not None:
            self._batch += data
            return
        with error_check("Could not write to serial device"):
            self.serialPortOrig.write(data)

    @contextlib.contextmanager
    def batch(self):
        """Frames sent inside go out in one write at the end."""
        self._batch = bytearray()
        try:
            yield
        finally:
            data, self._batch = self._batch, None
            if data:
                with error_check("Could not write to serial device"):
                    self.serialPortOrig.write(bytes(data))

    def send(self, msg, timeout: float | None = None) -> None:
        # The same timeout every time: python-can reconfigures the port when it changes.
        super().send(msg, self.write_timeout_s)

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
