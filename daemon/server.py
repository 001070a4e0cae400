"""The control socket: JSON lines over a Unix domain socket, one request and one reply per line.

Request:  {"id": 7, "op": "plan", "to_fruit": "tomato-1"}
Reply:    {"id": 7, "ok": true, "result": {...}}
Error:    {"id": 7, "ok": false, "error": {"code": "invalid_goal", "message": "..."}}

A malformed line gets a structured error too (with "id": null when none could be read) and the
connection stays open for the next request; nothing a client sends reaches a traceback. The
operations and their fields are in docs/control-api.md.
"""

from __future__ import annotations

import json
import os
import socket
import socketserver
import threading
from pathlib import Path
from typing import Any, Callable

from daemon.errors import InputError, InvalidConfigurationError, NoPathError, PickdError, UnreachableError
from daemon.scene import parse_scene
from daemon.supervisor import RequestError, Supervisor
from daemon.wire import plan_to_dict, target_from_request

MAX_REQUEST_BYTES = 1 << 20  # a scene from a vision system fits comfortably
IDLE_TIMEOUT_S = 300.0


class ApiError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def _error_code(exc: Exception) -> str:
    if isinstance(exc, (RequestError, ApiError)):
        return exc.code
    if isinstance(exc, UnreachableError):
        return "unreachable"
    if isinstance(exc, InvalidConfigurationError):
        return "invalid_goal"
    if isinstance(exc, NoPathError):
        return "no_path"
    if isinstance(exc, InputError):
        return "bad_input"
    return "error"


class ControlApi:
    def __init__(self, supervisor: Supervisor, log=None):
        self.sup = supervisor
        self.log = log
        self.ops: dict[str, Callable[[dict], Any]] = {
            "status": lambda r: self.sup.status(),
            "scene.set": self._scene_set,
            "plan": self._plan,
            "execute": self._execute,
            "stop": lambda r: self.sup.stop(),
            "reset": lambda r: self.sup.reset(),
            "home": self._home,
        }

    def _seed(self, req: dict) -> int:
        seed = req.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise InputError(f"seed: expected an integer, got {seed!r}")
        return seed

    def _start(self, req: dict):
        if req.get("from_deg") is None:
            return None
        import numpy as np

        from daemon.wire import _numbers
        return np.radians(_numbers(req["from_deg"], self.sup.profile.dof, "from_deg"))

    def _scene_set(self, req: dict) -> dict:
        if "scene" not in req:
            raise InputError("scene.set: missing field 'scene' (the scene file's keys as an object)")
        scene = parse_scene(req["scene"], "scene")
        return self.sup.set_scene(scene, req["scene"])

    def _plan(self, req: dict) -> dict:
        target = target_from_request(req, self.sup.profile.dof)
        stored = self.sup.plan(target, self._start(req), self._seed(req))
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)}

    def _execute(self, req: dict) -> dict:
        if "plan_id" in req:
            if not isinstance(req["plan_id"], str):
                raise InputError(f"plan_id: expected a string, got {req['plan_id']!r}")
            stored = self.sup.execute(req["plan_id"])
        else:
            target = target_from_request(req, self.sup.profile.dof)
            stored = self.sup.execute(self.sup.plan(target, None, self._seed(req)).plan_id)
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)}

    def _home(self, req: dict) -> dict:
        stored = self.sup.home(self._seed(req))
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)}

    def handle_line(self, line: bytes) -> dict:
        """One request line to one reply object; never raises."""
        rid = None
        try:
            try:
                req = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise ApiError("malformed", f"request is not valid JSON: {exc}") from None
            if not isinstance(req, dict):
                raise ApiError("malformed", f"request must be a JSON object, got {type(req).__name__}")
            rid = req.get("id")
            if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (int, str))):
                rid = None
                raise ApiError("bad_request", "id: expected an integer or a string")
            op = req.get("op")
            if not isinstance(op, str):
                raise ApiError("bad_request", "op: missing (one of " + ", ".join(self.ops) + ")")
            if op not in self.ops:
                raise ApiError("unknown_op", f"op {op!r} is unknown (known: {', '.join(self.ops)})")
            result = self.ops[op](req)
            return {"id": rid, "ok": True, "result": result}
        except (PickdError, ApiError) as exc:
            code = _error_code(exc)
            if self.log is not None:
                self.log.info("request_refused", code=code, message=str(exc))
            return {"id": rid, "ok": False, "error": {"code": code, "message": str(exc)}}
        except Exception as exc:  # a bug: answer, log it with its traceback, keep serving
            if self.log is not None:
                self.log.exception("request_failed", error=repr(exc))
            return {"id": rid, "ok": False, "error": {"code": "internal", "message": f"{type(exc).__name__}: {exc}"}}


class _Handler(socketserver.StreamRequestHandler):
    timeout = IDLE_TIMEOUT_S

    def handle(self) -> None:
        api: ControlApi = self.server.api  # type: ignore[attr-defined]
        while True:
            try:
                line = self.rfile.readline(MAX_REQUEST_BYTES + 1)
            except (socket.timeout, OSError):
                return
            if not line:
                return
            if len(line) > MAX_REQUEST_BYTES and not line.endswith(b"\n"):
                reply = {"id": None, "ok": False,
                         "error": {"code": "too_large", "message": f"request exceeds {MAX_REQUEST_BYTES} bytes"}}
                self._send(reply)
                return
            if not line.strip():
                continue
            if not self._send(api.handle_line(line)):
                return

    def _send(self, reply: dict) -> bool:
        try:
            self.wfile.write(json.dumps(reply, separators=(",", ":")).encode() + b"\n")
            self.wfile.flush()
            return True
        except OSError:
            return False


class ControlServer(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, path: Path, api: ControlApi, mode: int = 0o660):
        self.socket_path = Path(path)
        self.api = api
        self.socket_path.parent.mkdir(parents=True, exist_ok=True)
        if self.socket_path.exists():
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(str(self.socket_path))
                probe.close()
                raise OSError(f"another pickd is serving {self.socket_path}")
            except (ConnectionRefusedError, FileNotFoundError):
                self.socket_path.unlink()  # a stale socket from a crashed daemon
            finally:
                probe.close()
        super().__init__(str(self.socket_path), _Handler)
        os.chmod(self.socket_path, mode)

    def serve_in_thread(self) -> threading.Thread:
        t = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.2}, name="control", daemon=True)
        t.start()
        return t

    def close(self) -> None:
        self.shutdown()
        self.server_close()
        try:
            self.socket_path.unlink()
        except FileNotFoundError:
            pass
