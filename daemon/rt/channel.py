"""Non-blocking hand-offs between the real-time process and the rest of pickd, over pipes.

A pipe is the one hand-off that needs no lock both sides share: the kernel orders the bytes, a
write is a system call with full memory barriers on every architecture, and a non-blocking end
never waits. Frames are a 5-byte header (kind, length) and a payload.

- `FrameWriter` (the real-time side): never blocks. What the pipe cannot take now stays in its
  own buffer and goes first on the next tick, so frames keep their order; a tick sample offered
  while anything is still pending is dropped and counted (`dropped_ticks`) rather than queued, so
  a stalled reader cannot grow the real-time process's memory. Events (rare, small) are always
  kept.
- `FrameReader`: reads whatever is there and returns the complete frames; a frame still on its way
  waits for the next call. The real-time side reads its commands with it, never blocking on a
  frame the sender has not finished writing.
- `send_frame`: a blocking write, for the side that is not real-time.
"""

from __future__ import annotations

import fcntl
import os
import struct

HEADER = struct.Struct("<BI")
KIND_TICK = 1
KIND_EVENT = 2
KIND_COMMAND = 3
F_SETPIPE_SZ = 1031  # linux/fcntl.h
PIPE_BYTES = 1 << 20  # ~2600 tick samples: 10 s of a stalled reader at 250 Hz before one is dropped
# One read's buffer: below malloc's mmap threshold (128 KiB), so an empty read allocates no fresh
# pages (with mlockall every fresh page would be faulted in at once, in the tick).
READ_BYTES = 1 << 16


def widen_pipe(fd: int, size: int = PIPE_BYTES) -> int:
    """Ask the kernel for a larger pipe buffer (up to /proc/sys/fs/pipe-max-size); what it gave."""
    try:
        return fcntl.fcntl(fd, F_SETPIPE_SZ, size)
    except OSError:
        return 65536


class FrameWriter:
    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.capacity_bytes = widen_pipe(fd)
        self._pending = bytearray()
        self.dropped_ticks = 0
        self.broken = False  # the reader is gone (EPIPE)

    def _write(self, data) -> None:
        if self._pending:
            self._pending += data
            self.flush()
            return
        try:
            n = os.write(self.fd, data)
        except BlockingIOError:
            n = 0
        except (BrokenPipeError, OSError):
            self.broken = True
            return
        if n < len(data):
            self._pending += memoryview(data)[n:]

    def flush(self) -> None:
        """Write what is pending, as far as the pipe takes it."""
        while self._pending and not self.broken:
            try:
                n = os.write(self.fd, self._pending)
            except BlockingIOError:
                return
            except (BrokenPipeError, OSError):
                self.broken = True
                return
            del self._pending[:n]

    def tick(self, payload) -> bool:
        """A tick sample; dropped (False) while earlier frames still wait for room."""
        if self._pending:
            self.flush()
            if self._pending:
                self.dropped_ticks += 1
                return False
        self._write(HEADER.pack(KIND_TICK, len(payload)) + payload)
        return True

    def frame(self, kind: int, payload: bytes) -> None:
        self._write(HEADER.pack(kind, len(payload)) + payload)

    @property
    def pending_bytes(self) -> int:
        return len(self._pending)


class FrameReader:
    def __init__(self, fd: int, blocking: bool = False):
        self.fd = fd
        os.set_blocking(fd, blocking)
        self._buf = bytearray()
        self.eof = False

    def read(self, max_bytes: int = READ_BYTES) -> list[tuple[int, bytes]]:
        """Complete frames that have arrived (reads once; an empty pipe gives [])."""
        try:
            data = os.read(self.fd, max_bytes)
            if not data:
                self.eof = True
            self._buf += data
        except BlockingIOError:
            pass
        except OSError:
            self.eof = True
        return self.frames()

    def frames(self) -> list[tuple[int, bytes]]:
        out = []
        buf, pos, size = self._buf, 0, HEADER.size
        while len(buf) - pos >= size:
            kind, length = HEADER.unpack_from(buf, pos)
            if len(buf) - pos - size < length:
                break
            out.append((kind, bytes(buf[pos + size : pos + size + length])))
            pos += size + length
        if pos:
            del buf[:pos]
        return out


def send_frame(fd: int, kind: int, payload: bytes) -> None:
    """Blocking write of one whole frame (the non-real-time side)."""
    view = memoryview(HEADER.pack(kind, len(payload)) + payload)
    while view:
        n = os.write(fd, view)
        view = view[n:]
