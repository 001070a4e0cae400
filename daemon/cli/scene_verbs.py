"""`pickctl scene set` and `pickctl scene update`: a scene, or changes to it, sent to pickd (issue
#31). The files are read here, by the client (pickd reads no file a client names): a cloud's
file, in the scene or given with --cloud, goes as its points in base64 float32 (`points_b64`),
12 bytes a point (a request is at most 1 MB: ~85k points)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from daemon.cli.client import Client
from daemon.cli.daemon_verbs import socket_path
from daemon.core.cloud_io import read_cloud
from daemon.core.scene import points_b64
from mk2spec.errors import InputError


def _file_items(path: str) -> dict:
    """A scene file's keys, each cloud's `file` (relative to it) read into `points_b64`."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"scene {path}: cannot read: {exc.strerror}") from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(
            f"scene {path}: not valid {'JSON' if p.suffix.lower() == '.json' else 'TOML'}: {exc}"
        ) from None
    for item in data.get("cloud", []) if isinstance(data.get("cloud"), list) else []:
        if isinstance(item, dict) and isinstance(item.get("file"), str):
            item["points_b64"] = points_b64(read_cloud(p.parent / item.pop("file")))
    return data


def _cloud_items(args) -> list[dict]:
    return [
        {"name": Path(f).stem, "points_b64": points_b64(read_cloud(f)), "resolution_m": args.cloud_resolution}
        for f in args.cloud
    ]


def cmd_scene_send(args) -> int:
    if args.scene_command == "set":
        scene = _file_items(args.file)
        scene["cloud"] = [*scene.get("cloud", []), *_cloud_items(args)]
        request = {"scene": scene}
    else:
        put = _file_items(args.put) if args.put else {}
        put.pop("name", None)
        put.pop("drop", None)
        put.pop("description", None)
        if args.cloud:
            put["cloud"] = [*put.get("cloud", []), *_cloud_items(args)]
        if not put and not args.remove:
            raise InputError("scene update: give --put FILE, --cloud FILE or --remove NAME")
        request = {"set": put, "remove": list(args.remove)}
    with Client(socket_path(args)) as c:
        reply = c.call(f"scene.{args.scene_command}", **request)
    if args.json:
        print(json.dumps(reply))
        return 0
    parts = [f"scene {reply['name']} v{reply['version']}"]
    for key in ("added", "replaced", "removed"):
        if reply.get(key):
            parts.append(f"{key} {', '.join(reply[key])}")
    if "path" in reply:
        parts.append(
            f"path ahead {reply['path']}" + (f" ({reply['blocked']}): replanning" if reply.get("blocked") else "")
        )
    if reply.get("warning"):
        parts.append(f"warning: {reply['warning']}")
    print("; ".join(parts))
    return 0
