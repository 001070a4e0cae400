"""The control socket: JSON lines over a Unix domain socket, one request and one reply per line.

Request:  {"id": 7, "op": "plan", "to_fruit": "tomato-1"}
Reply:    {"id": 7, "ok": true, "result": {...}}
Error:    {"id": 7, "ok": false, "error": {"code": "invalid_goal", "message": "..."}}

A malformed line gets a structured error too (with "id": null when none could be read) and the
connection stays open for the next request; nothing a client sends reaches a traceback. The
operations and their fields are in docs/control-api.md.
"""

from __future__ import annotations

import grp
import json
import os
import socket
import socketserver
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.core.scene import parse_scene
from daemon.core.wire import plan_to_dict, target_from_request
from daemon.rt.cpus import urgent
from daemon.runtime.supervisor import RequestError, Supervisor
from mk2spec.errors import (
    InputError,
    InvalidConfigurationError,
    NoPathError,
    PickdError,
    UnreachableError,
)

MAX_REQUEST_BYTES = 1 << 20  # a scene from a vision system fits comfortably
# Operations that move the arm or change what it will do: only for permitted peers. `stop` is
# not among them: whoever may reach the socket may stop the arm.
# `pause` neither: it stops the arm on its path too, to be resumed.
MOTION_OPS = frozenset({"execute", "home", "reset", "scene.set", "scene.update", "pick", "resume", "speed"})


@dataclass(frozen=True)
class Peer:
    """The connecting process, from SO_PEERCRED (and its supplementary groups from /proc)."""

    pid: int
    uid: int
    gid: int
    groups: frozenset[int]

    @classmethod
    def of(cls, sock: socket.socket) -> Peer:
        raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        pid, uid, gid = struct.unpack("3i", raw)
        groups = {gid}
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("Groups:"):
                    groups |= {int(g) for g in line.split()[1:]}
        except (OSError, ValueError):
            pass
        return cls(pid, uid, gid, frozenset(groups))


@dataclass(frozen=True)
class AccessPolicy:
    """Root and pickd's own user may do everything; others need one of the permitted groups."""

    permitted_groups: tuple[str, ...] = ()
    owner_uid: int = field(default_factory=os.getuid)

    @property
    def permitted_gids(self) -> dict[int, str]:
        out = {}
        for name in self.permitted_groups:
            try:
                out[grp.getgrnam(name).gr_gid] = name
            except KeyError:
                pass
        return out

    def may_command(self, peer: Peer | None) -> bool:
        if peer is None:  # in-process callers
            return True
        return peer.uid in (0, self.owner_uid) or bool(peer.groups & set(self.permitted_gids))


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
    def __init__(self, supervisor: Supervisor, log=None, policy: AccessPolicy = AccessPolicy()):
        self.sup = supervisor
        self.log = log
        self.policy = policy
        self._arrival = threading.local()  # .ns: when the request being handled was read (its thread's)
        self.ops: dict[str, Callable[[dict], Any]] = {
            "status": lambda r: self.sup.status(),
            "scene.set": self._scene_set,
            "scene.update": self._scene_update,
            "plan": self._plan,
            "execute": self._execute,
            "stop": lambda r: self.sup.stop(),
            "pause": lambda r: self.sup.pause(),
            "resume": lambda r: self.sup.resume(),
            "speed": self._speed,
            "reset": lambda r: self.sup.reset(),
            "home": self._home,
            "pick": self._pick,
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

        from daemon.core.wire import _numbers

        return np.radians(_numbers(req["from_deg"], self.sup.profile.dof, "from_deg"))

    def _scene_set(self, req: dict) -> dict:
        if "scene" not in req:
            raise InputError("scene.set: missing field 'scene' (the scene file's keys as an object)")
        received_ns = getattr(self._arrival, "ns", None)
        with urgent():  # the path ahead is checked, and the arm stopped, within 20 ms of the arrival
            scene = parse_scene(req["scene"], "scene", files=False)
            return self.sup.set_scene(scene, req["scene"], received_ns)

    def _scene_update(self, req: dict) -> dict:
        if "set" not in req and "remove" not in req:
            raise InputError("scene.update: give 'set' (items by kind, as in a scene file) and/or 'remove' (names)")
        received_ns = getattr(self._arrival, "ns", None)
        with urgent():  # as scene.set: the path ahead checked within 20 ms of the arrival
            return self.sup.update_scene(req.get("set"), req.get("remove"), received_ns)

    def _motion(self, req: dict) -> str:
        motion = req.get("motion", "smooth")
        if motion not in ("smooth", "stops"):
            raise InputError(f'motion: expected "smooth" or "stops", got {motion!r}')
        return motion

    def _plan(self, req: dict) -> dict:
        target = target_from_request(req, self.sup.profile.dof)
        stored = self.sup.plan(target, self._start(req), self._seed(req), motion=self._motion(req))
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan, 1.0 / self.sup.settings.rate_hz)}

    def _execute(self, req: dict) -> dict:
        if "plan_id" in req:
            if not isinstance(req["plan_id"], str):
                raise InputError(f"plan_id: expected a string, got {req['plan_id']!r}")
            stored = self.sup.execute(req["plan_id"])
        elif req.get("replace", False) is not False:
            if req["replace"] is not True:
                raise InputError(f"replace: expected true or false, got {req['replace']!r}")
            out = self.sup.replace(target_from_request(req, self.sup.profile.dof), self._seed(req))
            return {
                "plan_id": out["plan_id"],
                "replaced": True,
                "hand_over_in_s": out["hand_over_in_s"],
                "stopped_first": out.get("stopped_first", False),  # program mode: a stop, then the new motion
                **plan_to_dict(out["plan"]),
            }
        else:
            target = target_from_request(req, self.sup.profile.dof)
            stored = self.sup.execute(self.sup.plan(target, None, self._seed(req), motion=self._motion(req)).plan_id)
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)}

    def _pick(self, req: dict) -> dict:
        """{"op": "pick", "fruits": ["tomato-1", ...]} or "fruits": "all" (the default)."""
        fruits = req.get("fruits", "all")
        if fruits == "all":
            names = None
        elif isinstance(fruits, list) and fruits and all(isinstance(f, str) and f for f in fruits):
            names = fruits
        else:
            raise InputError(f'fruits: expected "all" or a list of fruit names, got {fruits!r}')
        runner = self.sup.pick(names)
        return {"cycle_id": runner.cycle_id, "fruits": list(runner.names)}

    def _speed(self, req: dict) -> dict:
        """{"op": "speed", "override": 0.5}: the speed override for every plan to come."""
        if "override" not in req:
            raise InputError("speed: missing field 'override' (a number in [0.05, 1.0])")
        return self.sup.set_speed(req["override"])

    def _home(self, req: dict) -> dict:
        stored = self.sup.home(self._seed(req))
        return {"plan_id": stored.plan_id, **plan_to_dict(stored.plan)}

    def handle_line(self, line: bytes, peer: Peer | None = None) -> dict:
        """One request line to one reply object; never raises."""
        self._arrival.ns = time.monotonic_ns()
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
            if op in MOTION_OPS and not self.policy.may_command(peer):
                if self.log is not None:
                    self.log.warning("request_forbidden", op=op, uid=peer.uid, gid=peer.gid, pid=peer.pid)
                raise ApiError(
                    "forbidden",
                    f"{op} is only for root, pickd's own user and the groups "
                    f"{', '.join(self.policy.permitted_groups) or '(none)'}; "
                    f"uid {peer.uid} is in none of them",
                )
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
    def setup(self) -> None:
        self.timeout = self.server.idle_timeout_s  # type: ignore[attr-defined]
        super().setup()

    def handle(self) -> None:
        api: ControlApi = self.server.api  # type: ignore[attr-defined]
        try:
            peer = Peer.of(self.connection)
        except OSError:
            peer = Peer(-1, -1, -1, frozenset())  # credentials unknown: read-only
        if not self.server.admit():  # type: ignore[attr-defined]
            self._send({"id": None, "ok": False, "error": {"code": "busy", "message": "too many clients"}})
            return
        try:
            self._serve(api, peer)
        finally:
            self.server.leave()  # type: ignore[attr-defined]

    def _serve(self, api: ControlApi, peer: Peer) -> None:
        while True:
            try:
                line = self.rfile.readline(MAX_REQUEST_BYTES + 1)
            except (TimeoutError, OSError):
                return
            if not line:
                return
            if len(line) > MAX_REQUEST_BYTES and not line.endswith(b"\n"):
                reply = {
                    "id": None,
                    "ok": False,
                    "error": {"code": "too_large", "message": f"request exceeds {MAX_REQUEST_BYTES} bytes"},
                }
                self._send(reply)
                return
            if not line.strip():
                continue
            if not self._send(api.handle_line(line, peer)):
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

    def __init__(
        self,
        path: Path,
        api: ControlApi,
        mode: int = 0o660,
        group: str = "",
        max_clients: int = 16,
        idle_timeout_s: float = 60.0,
    ):
        self.socket_path = Path(path)
        self.api = api
        self.max_clients = max_clients
        self.idle_timeout_s = idle_timeout_s
        self._clients = 0
        self._clients_lock = threading.Lock()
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
        if group:
            os.chown(self.socket_path, -1, grp.getgrnam(group).gr_gid)
        os.chmod(self.socket_path, mode)

    def admit(self) -> bool:
        with self._clients_lock:
            if self._clients >= self.max_clients:
                return False
            self._clients += 1
            return True

    def leave(self) -> None:
        with self._clients_lock:
            self._clients -= 1

    def serve_in_thread(self) -> threading.Thread:
        t = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05}, name="control", daemon=True)
        t.start()
        return t

    def close(self) -> None:
        self.shutdown()
        self.server_close()
        try:
            self.socket_path.unlink()
        except FileNotFoundError:
            pass
