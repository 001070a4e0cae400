"""A client of pickd's control socket (used by pickctl and the tests)."""

from __future__ import annotations

import grp
import itertools
import json
import os
import socket
from pathlib import Path
from typing import Any


class DaemonUnreachable(Exception):
    exit_code = 1


class DaemonError(Exception):
    """The daemon answered with a structured error."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{message} [{code}]")
        self.code = code
        self.message = message

    @property
    def exit_code(self) -> int:
        if self.code in ("bad_input", "invalid_goal", "unreachable", "unknown_op", "bad_request", "malformed"):
            return 2
        if self.code == "no_path":
            return 3
        return 4


def _permission_denied(path: Path) -> str:
    """One line: which socket, which group may open it, how to join (the socket is 0660, its
    group `server.socket_group`, by default the daemon's own)."""
    try:
        gid = os.stat(path).st_gid
        group = grp.getgrgid(gid).gr_name
    except (OSError, KeyError):
        return f"may not open pickd's socket {path} (permission denied; its directory is closed to you too)"
    return (
        f"may not open pickd's socket {path} (permission denied): it is open to the group {group!r}; "
        f"join it (sudo usermod -aG {group} $USER, then log in again)"
    )


class Client:
    def __init__(self, path: str | Path, timeout_s: float = 180.0):
        self.path = Path(path)
        self._ids = itertools.count(1)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(str(self.path))
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            self._sock.close()
            raise DaemonUnreachable(
                f"no pickd is listening on {self.path} ({exc.strerror}); start it with 'pickd' "
                f"or give --socket / PICKD_SOCKET"
            ) from None
        except PermissionError:
            self._sock.close()
            raise DaemonUnreachable(_permission_denied(self.path)) from None
        self._file = self._sock.makefile("rwb")

    def request(self, op: str, **fields: Any) -> dict:
        """The whole reply object; DaemonUnreachable (one line, never a traceback) when pickd is gone."""
        rid = next(self._ids)
        try:
            self._file.write(json.dumps({"id": rid, "op": op, **fields}).encode() + b"\n")
            self._file.flush()
            line = self._file.readline()
        except TimeoutError:
            raise DaemonUnreachable(
                f"pickd on {self.path} did not answer {op!r} within {self._sock.gettimeout():.0f} s"
            ) from None
        except OSError as exc:
            raise DaemonUnreachable(
                f"pickd on {self.path} went away during {op!r} ({exc.strerror or type(exc).__name__})"
            ) from None
        if not line:
            raise DaemonUnreachable(f"pickd on {self.path} closed the connection during {op!r}")
        try:
            return json.loads(line)
        except ValueError:
            raise DaemonUnreachable(f"pickd on {self.path} sent a broken reply to {op!r}: {line[:80]!r}") from None

    def call(self, op: str, **fields: Any) -> Any:
        """The result, or DaemonError with the daemon's code and message."""
        reply = self.request(op, **fields)
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise DaemonError(err.get("code", "error"), err.get("message", "unknown error"))
        return reply["result"]

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass  # the peer is gone; nothing left to flush
        finally:
            self._sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
