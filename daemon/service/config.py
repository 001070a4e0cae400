"""pickd's configuration: a TOML file (default /etc/pickd/pickd.toml), every key optional.

    [hal]
    backend = "sim"                 # a name from hal.BACKENDS
    [hal.sim]                       # settings of that backend (mk2spec.model.SimParams)
    [loop]
    rate_hz = 250.0
    span_s = 0.2                    # the future each tick hands a buffered drive (a host stall it rides through)
    max_consecutive_overruns = 5
    realtime_priority = 50          # SCHED_FIFO priority of the real-time process; 0 = normal scheduling
    dead_after_s = 0.5              # a real-time process that has not ticked for this long: FAULT
    lock_memory = true              # mlockall in the real-time process, when permitted
    cpu = "auto"                    # the real-time process's own CPU: "auto" (the last one), "none" or a number
    [robot]
    profile = ""                    # path to a profile TOML; "" = the shipped MK2
    [scene]
    file = ""                       # path to the start-up scene; "" = the shipped greenhouse
    [planner]
    margin_m = 0.01
    budget_s = 2.0                  # the planner's own CPU time per plan, s
    wall_limit_s = 10.0             # and the wall clock, s
    nice = 0                        # the planning worker's nice value (0-19)
    optimize_rounds = 16            # after the first answer, up to this many more while they pay (0: none)
    [motion]
    arrival_tolerance_deg = 0.05    # measured motion time ends when every joint stays this close (once commanded there)
    settle_timeout_s = 2.0          # a via point not reached in position within this is a fault
    start_tolerance_deg = 0.05      # a plan is executed only from where it starts
    [cycle]                         # the pick cycle (daemon.core.cycle, daemon.runtime.cycle)
    standoff_m = 0.08               # pre-grasp: this far back along the approach
    tcp_tolerance_m = 0.005         # the approach's TCP stays this close to its straight line
    detach = "pull"                 # "pull" (back along the approach) or "twist" (the roll joint)
    pull_m = 0.03
    twist_deg = 90.0
    grasp_attempts = 2              # closes that find nothing before the fruit is skipped
    gripper_timeout_s = 1.0         # an open or close not done by then is a fault
    [server]
    socket = ""                     # "" = $PICKD_SOCKET or $XDG_RUNTIME_DIR/pickd.sock or /tmp/pickd-UID.sock
    socket_group = ""               # group owning the socket (0660); "" = the daemon's own group
    permitted_groups = ["pickd"]    # may execute, home, reset, scene.set (root and pickd's own user always)
    max_clients = 16
    idle_timeout_s = 60.0
    [record]
    directory = ""                  # "" = $XDG_STATE_HOME/pickd/records (~/.local/state/pickd/records)
    keep_days = 30.0                # older records are deleted (at start and after each motion)
    max_files = 2000                # and the oldest beyond this many
    [state]
    directory = ""                  # "" = $XDG_STATE_HOME/pickd: the marker that detects an unclean exit

Every error names the key, the value and what was expected (`docs/configuration.md`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.rt.cpus import real_time_cpu
from daemon.rt.table import SPAN_S
from daemon.service.paths import default_record_dir, default_socket_path, default_state_dir
from mk2spec.errors import InputError
from mk2spec.tomlfile import load_toml

SPAN_MAX_S = 2.0  # the simulated drive's buffer (hal.sim.fieldbus.BUFFER_S)

DEFAULT_PATH = Path("/etc/pickd/pickd.toml")


@dataclass(frozen=True)
class Config:
    hal_backend: str = "sim"
    hal_settings: dict[str, Any] = field(default_factory=dict)
    rate_hz: float = 250.0
    span_s: float = SPAN_S  # the host stall a buffered drive rides through (daemon.rt.table)
    max_consecutive_overruns: int = 5
    realtime_priority: int = 50
    dead_after_s: float = 0.5  # no tick for this long while the real-time process lives: FAULT
    lock_memory: bool = True
    rt_cpu: int | str = "auto"  # daemon.rt.cpus.real_time_cpu's setting
    profile_path: Path | None = None
    scene_path: Path | None = None
    margin_m: float = 0.01
    budget_s: float = 2.0  # the planner's own CPU time
    wall_limit_s: float = 10.0  # and the wall-clock time a plan may take, however busy the cores
    planner_nice: int = 0  # the planning worker's nice value: never below the vision system's
    optimize_rounds: int = 16  # answers from more seeds after the first, the fastest motion kept
    arrival_tolerance_deg: float = 0.05
    settle_timeout_s: float = 2.0
    start_tolerance_deg: float = 0.05
    socket_path: Path = field(default_factory=default_socket_path)
    socket_group: str = ""
    permitted_groups: tuple[str, ...] = ("pickd",)
    max_clients: int = 16
    idle_timeout_s: float = 60.0
    record_dir: Path = field(default_factory=default_record_dir)
    keep_days: float = 30.0
    max_files: int = 2000
    state_dir: Path = field(default_factory=default_state_dir)
    cycle: dict[str, Any] = field(default_factory=dict)  # [cycle] as given (checked by CycleSettings)
    grasp_attempts: int = 2
    gripper_timeout_s: float = 1.0
    viz_enabled: bool = False  # the live view (daemon.service.viz): a Foxglove WebSocket server
    viz_host: str = "127.0.0.1"
    viz_port: int = 8765
    viz_rate_hz: float = 30.0
    source: str = "defaults"


_SCHEMA: dict[str, dict[str, tuple[type, ...]]] = {
    "hal": {"backend": (str,)},
    "loop": {
        "rate_hz": (int, float),
        "span_s": (int, float),
        "max_consecutive_overruns": (int,),
        "realtime_priority": (int,),
        "dead_after_s": (int, float),
        "lock_memory": (bool,),
        "cpu": (int, str),
    },
    "robot": {"profile": (str,)},
    "scene": {"file": (str,)},
    "planner": {
        "margin_m": (int, float),
        "budget_s": (int, float),
        "wall_limit_s": (int, float),
        "nice": (int,),
        "optimize_rounds": (int,),
    },
    "motion": {
        "arrival_tolerance_deg": (int, float),
        "settle_timeout_s": (int, float),
        "start_tolerance_deg": (int, float),
    },
    "cycle": {
        "standoff_m": (int, float),
        "tcp_tolerance_m": (int, float),
        "detach": (str,),
        "pull_m": (int, float),
        "twist_deg": (int, float),
        "flow": (bool,),
        "straight_m": (int, float),
        "grasp_attempts": (int,),
        "gripper_timeout_s": (int, float),
    },
    "server": {
        "socket": (str,),
        "socket_group": (str,),
        "permitted_groups": (list,),
        "max_clients": (int,),
        "idle_timeout_s": (int, float),
    },
    "record": {"directory": (str,), "keep_days": (int, float), "max_files": (int,)},
    "state": {"directory": (str,)},
    "viz": {"enabled": (bool,), "host": (str,), "port": (int,), "rate_hz": (int, float)},
}
_POSITIVE = {
    "grasp_attempts",
    "gripper_timeout_s",
    "rate_hz",
    "dead_after_s",
    "wall_limit_s",
    "margin_m",
    "budget_s",
    "arrival_tolerance_deg",
    "settle_timeout_s",
    "start_tolerance_deg",
    "max_consecutive_overruns",
    "max_clients",
    "idle_timeout_s",
    "keep_days",
    "max_files",
}


def parse_config(data: dict, source: str) -> Config:
    unknown = sorted(set(data) - set(_SCHEMA))
    if unknown:
        raise InputError(f"{source}: unknown section(s) {', '.join(unknown)} (known: {', '.join(_SCHEMA)})")
    values: dict[str, Any] = {}
    hal_settings: dict[str, Any] = {}
    for section, keys in _SCHEMA.items():
        body = data.get(section, {})
        if not isinstance(body, dict):
            raise InputError(f"{source}: [{section}] must be a table")
        backend = body.get("backend", "sim") if section == "hal" else None
        for key, value in body.items():
            where = f"{source}: {section}.{key}"
            if section == "hal" and key == backend and isinstance(value, dict):
                hal_settings = dict(value)
                continue
            if key not in keys:
                raise InputError(f"{where}: unknown key (known: {', '.join(keys)})")
            types = keys[key]
            if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
                raise InputError(f"{where}: expected {' or '.join(t.__name__ for t in types)}, got {value!r}")
            if isinstance(value, list) and not all(isinstance(v, str) and v for v in value):
                raise InputError(f"{where}: expected a list of group names, got {value!r}")
            if key in _POSITIVE and not value > 0:
                raise InputError(f"{where}: expected a value > 0, got {value!r}")
            values[f"{section}.{key}"] = value
    from hal import BACKENDS

    backend = values.get("hal.backend", "sim")
    if backend not in BACKENDS:
        raise InputError(f"{source}: hal.backend: unknown backend {backend!r} (known: {', '.join(sorted(BACKENDS))})")

    def path(key: str, must_exist: bool) -> Path | None:
        v = values.get(key, "")
        if not v:
            return None
        p = Path(v)
        if must_exist and not p.is_file():
            raise InputError(f"{source}: {key}: file {p} does not exist")
        return p

    kwargs: dict[str, Any] = dict(
        hal_backend=backend,
        hal_settings=hal_settings,
        rate_hz=float(values.get("loop.rate_hz", 250.0)),
        span_s=float(values.get("loop.span_s", SPAN_S)),
        max_consecutive_overruns=int(values.get("loop.max_consecutive_overruns", 5)),
        realtime_priority=int(values.get("loop.realtime_priority", 50)),
        profile_path=path("robot.profile", True),
        scene_path=path("scene.file", True),
        dead_after_s=float(values.get("loop.dead_after_s", 0.5)),
        lock_memory=bool(values.get("loop.lock_memory", True)),
        rt_cpu=values.get("loop.cpu", "auto"),
        margin_m=float(values.get("planner.margin_m", 0.01)),
        budget_s=float(values.get("planner.budget_s", 2.0)),
        wall_limit_s=float(values.get("planner.wall_limit_s", 10.0)),
        planner_nice=int(values.get("planner.nice", 0)),
        optimize_rounds=int(values.get("planner.optimize_rounds", 16)),
        arrival_tolerance_deg=float(values.get("motion.arrival_tolerance_deg", 0.05)),
        settle_timeout_s=float(values.get("motion.settle_timeout_s", 2.0)),
        start_tolerance_deg=float(values.get("motion.start_tolerance_deg", 0.05)),
        source=source,
    )
    if not 0 <= kwargs["span_s"] <= SPAN_MAX_S:
        raise InputError(
            f"{source}: loop.span_s: expected 0 (no look-ahead) to {SPAN_MAX_S:g} s (a drive's buffer is "
            f"finite), got {kwargs['span_s']:g}"
        )
    if not 0 <= kwargs["realtime_priority"] <= 99:
        raise InputError(
            f"{source}: loop.realtime_priority: expected 0 (normal) to 99, got {kwargs['realtime_priority']}"
        )
    try:
        real_time_cpu(kwargs["rt_cpu"], os.sched_getaffinity(0))
    except ValueError as exc:
        raise InputError(f"{source}: {exc}") from None
    if not 0 <= kwargs["planner_nice"] <= 19:
        raise InputError(f"{source}: planner.nice: expected 0 (the default) to 19, got {kwargs['planner_nice']}")
    if not 0 <= kwargs["optimize_rounds"] <= 1000:
        raise InputError(
            f"{source}: planner.optimize_rounds: expected 0 (the first answer only) to 1000, "
            f"got {kwargs['optimize_rounds']}"
        )
    if kwargs["wall_limit_s"] < kwargs["budget_s"]:
        raise InputError(
            f"{source}: planner.wall_limit_s: {kwargs['wall_limit_s']:g} s is below planner.budget_s "
            f"{kwargs['budget_s']:g} s (the wall-clock limit bounds the CPU budget from above)"
        )
    if values.get("server.socket"):
        kwargs["socket_path"] = Path(values["server.socket"])
    if values.get("record.directory"):
        kwargs["record_dir"] = Path(values["record.directory"])
    if values.get("state.directory"):
        kwargs["state_dir"] = Path(values["state.directory"])
    kwargs["socket_group"] = values.get("server.socket_group", "")
    if kwargs["socket_group"]:
        _gid(kwargs["socket_group"], f"{source}: server.socket_group")
    kwargs["permitted_groups"] = tuple(values.get("server.permitted_groups", ["pickd"]))
    kwargs["max_clients"] = int(values.get("server.max_clients", 16))
    kwargs["idle_timeout_s"] = float(values.get("server.idle_timeout_s", 60.0))
    kwargs["keep_days"] = float(values.get("record.keep_days", 30.0))
    kwargs["max_files"] = int(values.get("record.max_files", 2000))
    kwargs["viz_enabled"] = bool(values.get("viz.enabled", False))
    kwargs["viz_host"] = values.get("viz.host", "127.0.0.1")
    kwargs["viz_port"] = int(values.get("viz.port", 8765))
    if not 0 <= kwargs["viz_port"] <= 65535:
        raise InputError(f"{source}: viz.port: expected 0 (any free port) to 65535, got {kwargs['viz_port']}")
    kwargs["viz_rate_hz"] = float(values.get("viz.rate_hz", 30.0))
    if kwargs["viz_rate_hz"] > kwargs["rate_hz"]:
        raise InputError(
            f"{source}: viz.rate_hz: {kwargs['viz_rate_hz']:g} Hz is above loop.rate_hz {kwargs['rate_hz']:g} Hz "
            "(the view is fed by the loop's samples)"
        )
    kwargs["grasp_attempts"] = int(values.get("cycle.grasp_attempts", 2))
    kwargs["gripper_timeout_s"] = float(values.get("cycle.gripper_timeout_s", 1.0))
    kwargs["cycle"] = {
        k.split(".", 1)[1]: v
        for k, v in values.items()
        if k.startswith("cycle.") and k not in ("cycle.grasp_attempts", "cycle.gripper_timeout_s")
    }
    from daemon.core.cycle import CycleSettings

    try:
        CycleSettings(**kwargs["cycle"])
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    return Config(**kwargs)


def _gid(name: str, where: str) -> int:
    import grp

    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        raise InputError(f"{where}: group {name!r} does not exist") from None


def load_config(path: str | Path | None) -> Config:
    """The configuration at `path`; the defaults when path is None and the default file is absent."""
    if path is None:
        if not DEFAULT_PATH.is_file():
            return Config()
        path = DEFAULT_PATH
    return parse_config(load_toml(path, "config"), str(path))
