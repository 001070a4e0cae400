"""Serve the simulated controller on a real pseudo-terminal or on TCP, at a baud rate's pace.

Byte timing: at 8N1 a byte takes 10 bit times. A line from the host is acted on only once its
last byte would have arrived; replies leave one after another, each taking its own time on the
wire. So a driver sees the latencies and the throughput of the real link.
"""

from __future__ import annotations

import os
import select
import socket
import sys
import termios
import time

from firmware_sim.controller import Mk2Controller

_BAUDS = {
    getattr(termios, f"B{b}"): b
    for b in (
        1200,
        2400,
        4800,
        9600,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
        1152000,
        1500000,
        2000000,
    )
    if hasattr(termios, f"B{b}")
}


def pty_baud(fd: int, default: int) -> int:
    """The speed the host set on the pseudo-terminal (termios), else the default."""
    try:
        speed = termios.tcgetattr(fd)[5]
        return _BAUDS.get(speed, default) if speed else default
    except termios.error:
        return default


class PacedLink:
    """Uplink and downlink of one serial line, each busy for 10 bits per byte."""

    def __init__(self, baud: int):
        self.baud = baud
        self.in_free_s = 0.0
        self.out_free_s = 0.0
        self._in: list[tuple[float, bytes]] = []
        self._out: list[tuple[float, bytes]] = []

    def byte_time(self, n: int) -> float:
        return 10.0 * n / self.baud

    def arrived(self, data: bytes, now: float) -> None:
        """Bytes the host wrote at `now`. They come in at the line's pace, each line whole once its
        CR is in: a controller acts on a line then, not once the rest of the host's write is in
        too (four lines written at once held the first one's reply back ~140 ms at 9600 baud)."""
        self.in_free_s = self._queue(self._in, data, b"\r", max(self.in_free_s, now))

    def inbound_due(self, now: float) -> list[tuple[float, bytes]]:
        """The chunks whose last byte has arrived by now, with that arrival time."""
        due = [(t, d) for t, d in self._in if t <= now]
        self._in = [(t, d) for t, d in self._in if t > now]
        return due

    def send(self, data: bytes, now: float) -> None:
        """The controller's output at `now`, line by line at the line's pace (a reply behind a P
        frame comes once its own last byte is through, not the last byte of everything sent)."""
        if data:
            self.out_free_s = self._queue(self._out, data, b"\n", max(self.out_free_s, now))

    def _queue(self, pending: list[tuple[float, bytes]], data: bytes, end: bytes, t: float) -> float:
        """data cut after each `end` byte, each piece due when its last byte is through; returns
        when the line is free again."""
        parts = data.split(end)
        pieces = [part + end for part in parts[:-1]] + ([parts[-1]] if parts[-1] else [])
        for piece in pieces:
            t += self.byte_time(len(piece))
            pending.append((t, piece))
        return t

    def outbound_due(self, now: float) -> bytes:
        due = b"".join(d for t, d in self._out if t <= now)
        self._out = [(t, d) for t, d in self._out if t > now]
        return due


def serve_fd(read_fd: int, write, controller: Mk2Controller, baud_of, exit_after_s: float | None = None) -> None:
    """Run until the host side closes; `write(bytes)` sends, `baud_of()` tells the line speed."""
    link = PacedLink(baud_of())
    started = time.monotonic()
    while True:
        now = time.monotonic()
        if (
            exit_after_s is not None
            and controller.stream_started_s is not None
            and now - controller.stream_started_s > exit_after_s
        ):
            os._exit(3)  # the controller dies mid-move (fault injection)
        r, _, _ = select.select([read_fd], [], [], 0.0005)
        now = time.monotonic()
        if r:
            try:
                data = os.read(read_fd, 4096)
            except OSError:  # EIO: the host closed the pty
                data = b""
            if not data:
                if time.monotonic() - started > 0.0:
                    return
            link.baud = baud_of()
            link.arrived(data, now)
        for arrived_s, chunk in link.inbound_due(now):  # each line acts at its own arrival time
            controller.receive(chunk, arrived_s)
        controller.tick(now)
        link.send(controller.take_output(now), now)
        out = link.outbound_due(now)
        if out:
            try:
                write(out)
            except OSError:
                return


def open_raw_pty() -> tuple[int, int, str]:
    """A pseudo-terminal in raw mode (no echo, no line editing, no CR/LF translation): its master
    and slave fds and the slave's path, the device a host opens."""
    master, slave = os.openpty()
    attrs = termios.tcgetattr(slave)
    attrs[0] = attrs[1] = attrs[3] = 0
    attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    return master, slave, os.ttyname(slave)


def serve_pty(controller: Mk2Controller, baud: int | None, exit_after_s: float | None, out=sys.stdout) -> None:
    master, slave, name = open_raw_pty()
    print(f"PTY {name}", file=out, flush=True)
    # Keep our slave fd open, so the pty survives a host that closes and reopens it (a reconnect).
    while True:
        serve_fd(
            master,
            lambda b: os.write(master, b),
            controller,
            (lambda: baud) if baud else (lambda: pty_baud(slave, 9600)),
            exit_after_s,
        )
        time.sleep(0.05)


def serve_tcp(controller: Mk2Controller, port: int, baud: int, exit_after_s: float | None, out=sys.stdout) -> None:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    print(f"TCP socket://127.0.0.1:{srv.getsockname()[1]}", file=out, flush=True)
    while True:
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn:
            serve_fd(conn.fileno(), conn.sendall, controller, lambda: baud, exit_after_s)
