"""Where pickd keeps its socket and its state by default: what a client (pickctl) needs to find it,
without loading the daemon's configuration."""

from __future__ import annotations

import os
from pathlib import Path


def default_socket_path() -> Path:
    env = os.environ.get("PICKD_SOCKET")
    if env:
        return Path(env)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return Path(runtime) / "pickd.sock"
    return Path(f"/tmp/pickd-{os.getuid()}.sock")


def default_state_dir() -> Path:
    state = os.environ.get("XDG_STATE_HOME") or os.path.expanduser("~/.local/state")
    return Path(state) / "pickd"


def default_record_dir() -> Path:
    return default_state_dir() / "records"
