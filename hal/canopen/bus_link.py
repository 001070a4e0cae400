"""The CAN bus as the master holds it: opened from the settings (python-can, or our slcan that
writes a cycle at once), read by a receive thread of its own that hands every frame to canopen's
network, and, after a loss (the adapter gone, bus-off, the port vanishing), reopened with back-off
while `error` names the loss until the master's recover clears it."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

import can
import canopen

from hal.base import HardwareError
from hal.canopen.settings import CanopenSettings
from hal.canopen.slcan import SlcanBus

RECEIVE_WAIT_S = 0.05  # a receive call's longest wait: how soon the thread sees it is to stop
FIRST_BACKOFF_S = 0.25


class BusLink:
    def __init__(self, s: CanopenSettings, counts: dict, report: Callable[..., None], realtime: Callable[[], None]):
        self.s = s
        self.counts, self._report, self._realtime = counts, report, realtime
        self.bus: can.BusABC | None = None
        self.network: canopen.Network | None = None
        self.error: str | None = None  # the loss, until recover
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None

    def open(self) -> can.BusABC:
        kw = {"interface": self.s.interface, "channel": self.s.channel, "bitrate": self.s.bitrate}
        if self.s.interface == "virtual":
            kw.pop("bitrate")
        try:
            if self.s.interface == "slcan":  # python-can's, writing a cycle at once (hal.canopen.slcan)
                return SlcanBus(
                    self.s.channel,
                    tty_baudrate=self.s.tty_baudrate,
                    bitrate=self.s.bitrate,
                    sleep_after_open=self.s.open_delay_s,
                    on_garbled=self._garbled,
                )
            return can.Bus(**kw)
        except (can.CanError, OSError, ValueError) as exc:
            raise HardwareError(f"canopen: cannot open {self.s.interface} {self.s.channel}: {exc}") from None

    def _garbled(self, why: str) -> None:
        self.counts["garbled_lines"] += 1
        self._report("garbled", channel=self.s.channel, reason=why)

    def open_network(self) -> canopen.Network:
        """Open the bus and a network on it, for the nodes to be added before `start_receiving`."""
        self.bus = self.open()
        self.network = canopen.Network(self.bus)
        self.error = None
        return self.network

    def start_receiving(self) -> None:
        self._stop.clear()
        self._reader = threading.Thread(target=self._read_loop, name="canopen-reader", daemon=True)
        self._reader.start()

    def lost(self, why: str) -> None:
        """The link is lost (the first cause seen names it; the receive thread or a failed send)."""
        if self.error is None:
            self.error = f"link lost on {self.s.interface} {self.s.channel}: {why}"
            self.counts["link_lost"] += 1

    def batch(self):
        """One write for the cycle's frames where the bus can (slcan), else each on its own."""
        batch = getattr(self.bus, "batch", None)
        return batch() if batch is not None else contextlib.nullcontext()

    def wait_reopened(self, timeout_s: float) -> bool:
        """The receive thread reopens with back-off: whether the bus is open again in time."""
        deadline = time.monotonic() + timeout_s
        while self.bus is None and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.bus is not None

    def stop(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=2)
        self._close()

    def _close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError):
                pass

    def _read_loop(self) -> None:
        self._realtime()
        backoff = FIRST_BACKOFF_S
        while not self._stop.is_set():
            bus = self.bus
            try:
                if bus is None:
                    raise can.CanOperationError("bus closed")
                msg = bus.recv(RECEIVE_WAIT_S)
            except Exception as exc:  # noqa: BLE001 - whatever the interface raises is a link loss that
                # names it, never a receiver that silently stops (which the tick would call a silent bus)
                if self.error is None:
                    self.lost(str(exc) if isinstance(exc, (can.CanError, OSError)) else f"{type(exc).__name__}: {exc}")
                    self._report("link_lost", channel=self.s.channel, error=str(exc))
                self._close()
                if self._stop.wait(backoff):
                    return
                backoff = min(2 * backoff, self.s.reconnect_max_s)
                backoff = FIRST_BACKOFF_S if self._reopen() else backoff
                continue
            if msg is not None:
                self._receive(msg)

    def _reopen(self) -> bool:
        try:
            self.bus = self.open()
        except HardwareError:
            self.bus = None
            return False
        self.network.bus = self.bus
        self.counts["reconnects"] += 1
        self._report("link_reopened", level="info", channel=self.s.channel)
        return True

    def _receive(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.counts["error_frames"] += 1
            if msg.arbitration_id & 0x40:  # CAN_ERR_BUSOFF (socketcan)
                self.error = self.error or f"bus off on {self.s.channel}"
                self._report("bus_off", channel=self.s.channel)
            return
        if msg.is_remote_frame:
            return
        self.counts["frames_received"] += 1
        try:
            self.network.notify(msg.arbitration_id, msg.data, time.monotonic())
        except Exception as exc:  # noqa: BLE001 - a bad frame is counted, never fatal here
            self.counts["bad_frames"] += 1
            self._report("bad_frames", error=f"{type(exc).__name__}: {exc}")
