"""The MK2's serial line as the driver holds it (pyserial): the port, the reader thread that owns
its input outside streaming, the input handed to the tick while streaming, and the writes.

Who reads the port: outside streaming (set-up, commands, recovery, reconnection) the reader thread
owns the port's input: it splits lines and hands each to the driver (`on_line`, which parses it;
mk2spec.protocol never raises). Once streaming, the reader thread parks and hands the input to
the tick: `poll_input` takes whatever bytes have arrived (one non-blocking os.read, never a wait)
and splits them itself. So while the arm streams, no other thread of the real-time process wants
the interpreter lock: a state frame arriving mid-tick no longer wakes a thread that takes the lock
from the tick. Any end of streaming hands the input back to the reader first.

A failed read or write is the link lost (`error` names it) until the driver's recover clears it;
the reader reopens the port with back-off meanwhile."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable

import serial

from hal.base import HardwareError
from mk2spec import protocol as wire

OUT_BACKLOG_MAX = 4 * wire.SETPOINT_BYTES  # bytes the tick may be behind the port before the link counts as lost
READ_TIMEOUT_S = 0.02  # the reader's wait for a first byte: how soon it sees it is to park or stop
WRITE_TIMEOUT_S = 0.5  # pyserial's, for the writes outside the tick
FIRST_BACKOFF_S = 0.25


class SerialLink:
    def __init__(
        self,
        url: str,
        baud: int,
        reconnect_max_s: float,
        counts: dict,
        report: Callable[..., None],
        realtime: Callable[[], None],
        on_line: Callable[[bytes], None],
    ) -> None:
        self.url, self.baud, self.reconnect_max_s = url, baud, reconnect_max_s
        self.counts, self._report, self._realtime, self._on_line = counts, report, realtime, on_line
        self.port: serial.SerialBase | None = None
        self.error: str | None = None  # the loss, until the driver's recover clears it
        self.closing = threading.Event()  # shutdown: the reader (and the program worker) end
        self._reader: threading.Thread | None = None
        self._splitter = wire.LineSplitter()  # the port's input, split into lines: the reader's or the tick's
        self._input_lock = threading.Lock()  # taken only when the input changes hands, never by a steady tick
        self._tick_reads_wanted = False
        self.tick_reads = threading.Event()  # set: the reader has parked, the tick reads the port
        self._reader_wake = threading.Event()
        self._write_lock = threading.Lock()
        self.out_backlog = b""  # bytes of a tick's frame the port's buffer did not take yet
        self.last_line = b""  # the last line `send` wrote

    # --- opening, the reader, closing ----------------------------------------------------------
    def open(self) -> None:
        self.port = self._serial()
        self.error = None

    def _serial(self) -> serial.SerialBase:
        try:
            return serial.serial_for_url(
                self.url, baudrate=self.baud, timeout=READ_TIMEOUT_S, write_timeout=WRITE_TIMEOUT_S
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"mk2: cannot open {self.url}: {exc}") from None

    def start_reader(self) -> None:
        self.closing.clear()
        self._reader = threading.Thread(target=self._read_loop, name="mk2-reader", daemon=True)
        self._reader.start()

    def wait_reopened(self, timeout_s: float) -> bool:
        """The reader reopens with back-off: whether the port is open again in time."""
        deadline = time.monotonic() + timeout_s
        while self.port is None and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.port is not None

    def stop(self) -> None:
        self.closing.set()
        self.hand_input_to_reader()
        if self._reader is not None:
            self._reader.join(timeout=2)
        self._close()

    def _close(self) -> None:
        port, self.port = self.port, None
        self.out_backlog = b""  # never the rest of an old frame on a new link
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _read_loop(self) -> None:
        self._realtime()
        backoff = FIRST_BACKOFF_S
        while not self.closing.is_set():
            if self._tick_reads_wanted:
                self._park()
                continue
            port = self.port
            try:
                if port is None:
                    raise serial.SerialException("port closed")
                data = port.read(1)  # blocks up to the timeout for the first byte only
                if data and port.in_waiting:
                    data += port.read(port.in_waiting)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                self.lost(exc)
                self._close()
                if self.closing.wait(backoff):
                    return
                backoff = min(2 * backoff, self.reconnect_max_s)
                try:
                    self.port = self._serial()
                    self.counts["reconnects"] += 1
                    self._report("link_reopened", level="info", url=self.url)
                    backoff = FIRST_BACKOFF_S
                except HardwareError:
                    self.port = None
                continue
            self.feed(data)

    def lost(self, exc: Exception) -> None:
        """The port failed under a read (the reader's or the tick's): the link is lost, counted and
        reported once, until a reconnect or a recover clears it."""
        if self.error is None:
            self.error = f"link lost on {self.url}: {exc}"
            self.counts["link_lost"] += 1
            self._report("link_lost", url=self.url, error=str(exc))

    def feed(self, data: bytes) -> None:
        """Bytes from the port, split into lines, each to the driver; an overlong line is garbled."""
        splitter = self._splitter
        for line in splitter.feed(data):
            self._on_line(line)
        if splitter.overflows:
            self.counts["garbled"] += splitter.overflows
            splitter.overflows = 0

    # --- the input changing hands (reader thread <-> tick) ------------------------------------
    def _park(self) -> None:
        """The reader thread: hand the input to the tick and sleep until it is handed back."""
        with self._input_lock:
            if not self._tick_reads_wanted:
                return
            self.tick_reads.set()
        # Until handed back (tick_reads cleared, even if the tick is wanted again since: then the
        # read loop parks anew and sets it again).
        while self.tick_reads.is_set() and not self.closing.is_set():
            self._reader_wake.wait()  # no timeout: a periodic wake would take the lock from a tick
            self._reader_wake.clear()

    def hand_input_to_tick(self) -> None:
        """Streaming has begun: the reader parks at its next turn (within its read timeout); until
        then the tick keeps taking the states the reader parses."""
        with self._input_lock:
            self._tick_reads_wanted = True
        self._reader_wake.set()

    def hand_input_to_reader(self) -> None:
        """Streaming has ended (or is about to): the tick stops reading, the reader takes over."""
        with self._input_lock:
            self._tick_reads_wanted = False
            self.tick_reads.clear()
        self._reader_wake.set()

    def poll_input(self) -> None:
        """The tick's read of the port: what has arrived, without waiting (os.read on the
        non-blocking descriptor pyserial opened; ports without one, e.g. socket://, through
        in_waiting). A failure is the link lost: the reader takes the port back to reconnect."""
        port = self.port
        try:
            fd = getattr(port, "fd", None)
            if fd is not None:
                data = os.read(fd, 4096)
            else:
                waiting = port.in_waiting
                data = port.read(waiting) if waiting else b""
        except BlockingIOError:
            return
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            self.lost(exc)
            self.hand_input_to_reader()
            return
        if data:
            self.feed(data)

    # --- writes --------------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Outside the tick: pyserial's write (it waits up to its write timeout for the port)."""
        self.last_line = data  # (its echo, while the controller echoes, is no noise)
        port = self.port
        if port is None or self.error:
            raise HardwareError(f"mk2: {self.error or 'port not open'}")
        try:
            with self._write_lock:
                if self.out_backlog:  # what the tick's last write left, first
                    data, self.out_backlog = self.out_backlog + data, b""
                port.write(data)
        except (serial.SerialException, OSError) as exc:
            self.error = self.error or f"link lost on {self.url}: {exc}"
            raise HardwareError(f"mk2: {self.error}") from None

    def send_from_tick(self, data: bytes) -> None:
        """The tick's frames: one write on the non-blocking descriptor, never a wait. pyserial's
        write would wait (up to its write timeout) for the port to drain; a tick must not. What
        the kernel's buffer did not take goes first next time; more than OUT_BACKLOG_MAX bytes
        behind is a controller that no longer reads: a lost link."""
        port = self.port
        fd = getattr(port, "fd", None)
        if fd is None or self.error:
            self.send(data)
            return
        with self._write_lock:
            if self.out_backlog:
                data, self.out_backlog = self.out_backlog + data, b""
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                self.error = self.error or f"link lost on {self.url}: {exc}"
                raise HardwareError(f"mk2: {self.error}") from None
            if n < len(data):
                self.out_backlog = data[n:]
                self.counts["write_backlog"] += 1
                if len(self.out_backlog) > OUT_BACKLOG_MAX:
                    self.error = f"the controller takes no more bytes ({len(self.out_backlog)} waiting to go out)"
                    raise HardwareError(f"mk2: {self.error}")
