"""A USB-serial CAN adapter, simulated: the SLCAN (Lawicel) ASCII protocol on a pseudo-terminal,
bridged to a python-can bus at a CAN bit rate's pace.

Commands (each ends in CR; the answer is CR for OK, BELL for an error): `O` open the channel,
`C` close it, `S0`-`S8` the bit rate (10 kbit/s .. 1 Mbit/s; only while closed), `V` version,
`N` serial number, `F` status flags, `Z0`/`Z1` timestamps (accepted, not added), and the frames
`tIIILDD..` (11-bit id), `TIIIIIIIILDD..` (29-bit), `rIIIL` / `RIIIIIIIIL` (remote), answered `z`
/ `Z` (BELL while the bus is off). Frames from the bus come out as `tIIILDD..` while the channel is
open.

The wire: every frame, either way, occupies the one bus for its worst-case bit length
(mk2spec.canopen.frame_bits: 44 + 8n bits, stuffing, intermission) at the bit rate,
after the frame before it (first come, first served: arbitration by id is not modelled), and is
delivered when its last bit is on the wire. So a master sees the bus's latency and throughput.
"""

from __future__ import annotations

import heapq
import itertools
import os
import select
import sys
import threading
import time
from collections import deque

import can

from firmware_sim.punctuality import StallWatch
from firmware_sim.serve import open_raw_pty
from mk2spec.canopen import frame_bits

BITRATE_CODES = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
OK, ERROR = b"\r", b"\a"
HOST_BACKLOG_FRAMES = 256  # the adapter's buffer toward a host that is not reading (~5.6 KB)


def encode_frame(msg: can.Message) -> bytes:
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body).encode("ascii") + OK


def decode_frame(line: str) -> can.Message | None:
    """A `t`/`T`/`r`/`R` command as a message; None when malformed."""
    try:
        kind = line[0]
        extended = kind in "TR"
        n = 8 if extended else 3
        can_id = int(line[1 : 1 + n], 16)
        dlc = int(line[1 + n])
        if dlc > 8:
            return None
        remote = kind in "rR"
        data = b"" if remote else bytes.fromhex(line[2 + n : 2 + n + 2 * dlc])
        if not remote and len(data) != dlc:
            return None
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=remote, dlc=dlc, data=data)
    except (IndexError, ValueError):
        return None


class SlcanBridge:
    def __init__(self, bus: can.BusABC, bitrate: int = 1_000_000, bus_off=None, clock=time.monotonic):
        self.bus = bus
        self.bitrate = bitrate
        self.bus_off = bus_off or (lambda: False)  # callable: the simulated bus is off
        self.clock = clock
        self.open = False
        self.counters = {"to_bus": 0, "to_host": 0, "host_dropped": 0, "bad_commands": 0}
        self._wire_free = 0.0
        self._queue: list[tuple[float, int, str, object]] = []  # (due, n, "bus" | "host", payload)
        self._n = itertools.count()
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = os.pipe()
        self._to_host: deque[bytes] = deque()  # bytes for the host the pty has not taken yet
        self._stop = threading.Event()

    # --- the wire -------------------------------------------------------------------------------
    def _occupy(self, msg: can.Message, to: str) -> None:
        with self._lock:
            start = max(self.clock(), self._wire_free)
            self._wire_free = start + frame_bits(0 if msg.is_remote_frame else msg.dlc) / self.bitrate
            heapq.heappush(self._queue, (self._wire_free, next(self._n), to, msg))
        os.write(self._wake_w, b"x")

    def _due(self) -> list[tuple[str, object]]:
        now = self.clock()
        out = []
        with self._lock:
            while self._queue and self._queue[0][0] <= now:
                _, _, to, payload = heapq.heappop(self._queue)
                out.append((to, payload))
        return out

    def _next_due_s(self) -> float:
        with self._lock:
            return max(0.0, self._queue[0][0] - self.clock()) if self._queue else 0.05

    # --- the host's side --------------------------------------------------------------------------
    def command(self, line: str) -> bytes:
        """One SLCAN command line (without its CR); the answer to write back."""
        if not line:
            return OK
        c = line[0]
        if c in "tTrR":
            msg = decode_frame(line)
            if msg is None or not self.open:
                self.counters["bad_commands"] += 1
                return ERROR
            if self.bus_off():
                return ERROR
            self._occupy(msg, "bus")
            return (b"Z" if c in "TR" else b"z") + OK
        if c == "O":
            self.open = True
            self._to_host.clear()  # frames from before the channel was opened are no host's
            return OK
        if c == "L":
            self.open = True  # listen-only: accepted as open
            return OK
        if c == "C":
            self.open = False
            self._to_host.clear()
            return OK
        if line in BITRATE_CODES:
            if self.open:
                return ERROR
            self.bitrate = BITRATE_CODES[line]
            return OK
        if c == "V":
            return b"V1013" + OK
        if c == "N":
            return b"NPKD1" + OK
        if c == "F":
            return (b"FA0" if self.bus_off() else b"F00") + OK  # bus error + error passive while off
        if c == "Z":
            return OK
        self.counters["bad_commands"] += 1
        return ERROR

    def _from_bus(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                return
            if msg is not None and not msg.is_error_frame:
                self._occupy(msg, "host")

    def serve_pty(self, out=sys.stdout, exit_when=None) -> None:
        """Open a pseudo-terminal, print `SLCAN /dev/pts/N`, serve until killed. The slave end stays
        open here, so a host that closes and reopens it (a reconnect) finds it again. `exit_when`:
        a callable, true when the simulated adapter should vanish (fault injection)."""
        master, _slave, name = open_raw_pty()
        os.set_blocking(master, False)
        print(f"SLCAN {name}", file=out, flush=True)
        threading.Thread(target=self._from_bus, name="slcan-from-bus", daemon=True).start()
        pending = b""
        watch = StallWatch("slcan bridge loop", 0.06)  # it waits 50 ms at most for work
        while not self._stop.is_set():
            watch.beat()
            if exit_when is not None and exit_when():
                os._exit(3)
            waiting = [master] if self._to_host else []
            r, w, _ = select.select([master, self._wake_r], waiting, [], min(self._next_due_s(), 0.05))
            if w:
                self._write(master)
            if self._wake_r in r:
                os.read(self._wake_r, 4096)
            if master in r:
                try:
                    data = os.read(master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:  # EIO: no host has the pty open
                    data, pending = b"", b""
                    time.sleep(0.02)
                pending += data
                *lines, pending = pending.split(b"\r")
                replies = b"".join(self.command(line.decode("ascii", "replace").strip("\n")) for line in lines)
                if replies:
                    self._write(master, replies)
            for to, payload in self._due():
                if to == "bus":
                    try:
                        self.bus.send(payload)
                        self.counters["to_bus"] += 1
                    except can.CanError:
                        pass
                elif self.open:
                    self._write(master, encode_frame(payload))
                    self.counters["to_host"] += 1

    def _write(self, fd: int, data: bytes | None = None) -> None:
        """Whole frames and answers to the host, in order: what the pty does not take now waits
        (a partial write never cuts a frame); past the adapter's own buffer (HOST_BACKLOG_FRAMES
        frames) a new frame is dropped whole, as a real adapter's full receive FIFO drops it."""
        if data is not None:
            if len(self._to_host) >= HOST_BACKLOG_FRAMES:
                self.counters["host_dropped"] += 1  # the host is not reading
            else:
                self._to_host.append(data)
        while self._to_host:
            head = self._to_host[0]
            try:
                n = os.write(fd, head)
            except BlockingIOError:
                return
            except OSError:  # EIO: no host has the pty open; what waited is gone with it
                self._to_host.clear()
                return
            if n < len(head):
                self._to_host[0] = head[n:]
                return
            self._to_host.popleft()

    def stop(self) -> None:
        self._stop.set()
        os.write(self._wake_w, b"x")
