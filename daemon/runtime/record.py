"""MCAP records of every execution, written with the `mcap` library.

Channels (JSON message encoding, JSON schemas, so Foxglove opens the file):

    /setpoints     one per tick: the computed motion as sent (deg, deg/s, deg/s^2), and the tick's
                   timing: how late it woke (lateness_us), how long it worked (work_us), the
                   deadlines missed so far (missed)
    /joint_states  one per tick: what the controller reported (deg, deg/s, counts, flags)
    /plan          once: waypoints, segment times, profiles, computed motion time
    /events        supervisor transitions, requests, faults (with their reasons), the result

and, in Foxglove's well-known schemas (protobuf, from foxglove-sdk; daemon.runtime.foxglove_msgs),
when the recorder knows the robot and the scene:

    /tf            foxglove.FrameTransforms: every link frame of every joint state
    /scene         foxglove.SceneUpdate, at the start and at every scene change while the run records:
                   plants, boxes, fruits, crate, the arm's capsules
    /cloud         foxglove.PointCloud, each cloud of that scene: its occupied voxels' centres
    /log           foxglove.Log: every event, for Foxglove's Log panel

Every message's log_time is the epoch clock (ns): the daemon's monotonic clock
(`time.monotonic_ns()`, the `t_ns` field of every JSON message) plus one offset taken when the
record opened, so intervals within a record are exactly the monotonic ones. Records written
before this had log_time = t_ns (metadata `clock` says which).

The file is written without chunks and flushed at least every `flush_interval_s`, so a crash
loses at most that much: a file cut off mid-record still reads back, record by record, up to the
cut (`read_records` below does so).

The recorder lives in pickd's main process, never in the real-time one: the supervisor enqueues
each tick sample it receives, a writer thread encodes and writes, so disk stalls never reach a tick.
"""

from __future__ import annotations

import json
import math
import queue
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from daemon.core.scene import Scene
from daemon.runtime import foxglove_msgs  # loads foxglove-sdk (~10 MB, once) at start, not at the first motion
from mk2spec.robot.frames import joint_origins
from mk2spec.robot.profile import RobotProfile

_VEC = {"type": "array", "items": {"type": "number"}}
SCHEMAS: dict[str, dict] = {
    "/setpoints": {
        "title": "pickd.Setpoint",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer"},
            "seq": {"type": "integer"},
            "segment": {"type": "integer"},
            "phase": {"type": "string"},
            "position_deg": _VEC,
            "velocity_deg_s": _VEC,
            "acceleration_deg_s2": _VEC,
            "lateness_us": {"type": "number"},
            "work_us": {"type": "number"},
            "missed": {"type": "integer"},
        },
    },
    "/joint_states": {
        "title": "pickd.JointState",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer"},
            "seq": {"type": "integer"},
            "hardware_time_s": {"type": "number"},
            "position_deg": _VEC,
            "velocity_deg_s": _VEC,
            "counts": {"type": "array", "items": {"type": "integer"}},
            "in_position": {"type": "boolean"},
            "moving": {"type": "boolean"},
            "faults": {"type": "array", "items": {"type": "string"}},
        },
    },
    "/plan": {
        "title": "pickd.Plan",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer"},
            "plan_id": {"type": "string"},
            "scene": {"type": "string"},
            "waypoints_deg": {"type": "array", "items": _VEC},
            "segments": {"type": "array", "items": {"type": "object"}},
            "motion_time_s": {"type": "number"},
            "settle_s": {"type": "number"},
        },
    },
    "/events": {
        "title": "pickd.Event",
        "type": "object",
        "properties": {"t_ns": {"type": "integer"}, "event": {"type": "string"}, "level": {"type": "string"}},
    },
}


def _deg(values) -> list[float]:
    return [round(math.degrees(float(v)), 7) for v in values]


def json_message(t_ns: int, body: dict) -> bytes:
    """A JSON channel's message: `t_ns` first, angles (given in rad under *_deg keys as arrays) in
    deg; lists and plain numbers under those keys are in deg already."""
    out = {"t_ns": t_ns}
    for k, v in body.items():
        if k.endswith(("_deg", "_deg_s", "_deg_s2")) and not isinstance(v, (list, int, float, type(None))):
            out[k] = _deg(v)
        elif k == "counts":
            out[k] = [int(c) for c in v]
        else:
            out[k] = v
    return json.dumps(out, separators=(",", ":")).encode()


def setpoint_body(seq: int, sp, **timing: float) -> dict:
    return {
        "seq": seq,
        "segment": sp.segment,
        "phase": sp.phase.value,
        "position_deg": sp.position_rad,
        "velocity_deg_s": sp.velocity_rad_s,
        "acceleration_deg_s2": sp.acceleration_rad_s2,
        **timing,
    }


def state_body(seq: int, st) -> dict:
    return {
        "seq": seq,
        "hardware_time_s": st.hardware_time_s,
        "position_deg": st.position_rad,
        "velocity_deg_s": st.velocity_rad_s,
        "counts": st.counts,
        "in_position": st.in_position,
        "moving": st.moving,
        "faults": list(st.faults),
    }


@dataclass
class RunRecorder:
    path: Path
    metadata: dict[str, str] = field(default_factory=dict)
    flush_interval_s: float = 0.25
    profile: RobotProfile | None = None  # with it: /tf (and with the scene too: /scene)
    scene: Scene | None = None
    now_ns: Any = time.monotonic_ns  # the clock of the stamps given (a test rig's simulated one)
    counts: dict[str, int] = field(default_factory=dict, init=False)
    unwritable: int = field(default=0, init=False)  # messages that could not be encoded (record_error events)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile="", library="pickd")
        self._channels = {}
        for topic, schema in SCHEMAS.items():
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self.counts[topic] = 0
        self._epoch_offset_ns = time.time_ns() - self.now_ns()
        self._fox = None
        if self.profile is not None:
            self._fox = foxglove_msgs
            self._origins = joint_origins(self.profile)
            kinds = {"/tf": "FrameTransforms", "/log": "Log"}
            kinds |= {"/scene": "SceneUpdate", "/cloud": "PointCloud"} if self.scene else {}
            for topic, kind in kinds.items():
                schema = getattr(foxglove_msgs.fm, kind).get_schema()
                sid = self._writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
                self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding=schema.encoding, schema_id=sid
                )
                self.counts[topic] = 0
        meta = {
            "wall_clock_start": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "clock": "log_time: epoch ns (CLOCK_MONOTONIC + one offset); t_ns fields: CLOCK_MONOTONIC ns",
            "epoch_offset_ns": str(self._epoch_offset_ns),
            **{k: str(v) for k, v in self.metadata.items()},
        }
        self._writer.add_metadata("pickd", meta)
        self._file.flush()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._closed = False
        self._thread.start()
        if self._fox is not None and self.scene is not None:
            self._queue.put(("/scene", self.now_ns(), self.scene))

    def scene_changed(self, t_ns: int, scene: Scene) -> None:
        """A scene.set or scene.update while this run records: /scene again, and /cloud per cloud."""
        if self._fox is not None and self.scene is not None:
            self._queue.put(("/scene", t_ns, scene))

    # --- called by the supervisor: enqueue only -------------------------------------------------
    def setpoint(self, t_ns: int, seq: int, sp, **timing: float) -> None:
        """`timing`: the tick's lateness_us, work_us and missed, when known."""
        self._queue.put(("/setpoints", t_ns, setpoint_body(seq, sp, **timing)))

    def state(self, t_ns: int, seq: int, st) -> None:
        self._queue.put(("/joint_states", t_ns, state_body(seq, st)))

    def plan(self, t_ns: int, plan: dict[str, Any]) -> None:
        self._queue.put(("/plan", t_ns, dict(plan)))

    def event(self, t_ns: int, event: str, level: str = "info", **fields: Any) -> None:
        self._queue.put(("/events", t_ns, {"event": event, "level": level, **fields}))

    def close(self) -> None:
        """Write what is queued, the summary and the footer."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.finish()
        self._file.close()

    # --- the writer thread ----------------------------------------------------------------------
    def _epoch(self, t_ns: int) -> int:
        return t_ns + self._epoch_offset_ns

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        t = self._epoch(t_ns)
        seq = self.counts[topic]
        self._writer.add_message(self._channels[topic], log_time=t, publish_time=t, data=data, sequence=seq)
        self.counts[topic] += 1

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_interval_s)
            except queue.Empty:
                item = ()
            if item is None:
                break
            if item:
                try:
                    self._write(*item)
                except (TypeError, ValueError) as exc:  # a message that cannot be encoded: the record goes on
                    self.unwritable += 1
                    error = {"event": "record_error", "level": "error", "topic": item[0], "error": repr(exc)}
                    self._add("/events", item[1], json_message(item[1], error))
            if time.monotonic() - last_flush >= self.flush_interval_s:
                self._file.flush()
                last_flush = time.monotonic()
        self._file.flush()

    def _write(self, topic: str, t_ns: int, body) -> None:
        fox = self._fox
        if topic == "/scene":  # body: the scene, its clouds as point clouds beside it
            self._add("/scene", t_ns, fox.scene_update(body, self.profile, self._epoch(t_ns)).encode())
            for cloud in body.clouds:
                self._add("/cloud", t_ns, fox.point_cloud(cloud, self._epoch(t_ns)).encode())
        else:
            self._add(topic, t_ns, json_message(t_ns, body))
        if fox is not None and topic == "/joint_states":
            q_rad = body["position_deg"]  # still in rad: json_message converts a copy
            self._add("/tf", t_ns, fox.frame_transforms(self.profile, q_rad, self._epoch(t_ns), self._origins).encode())
        elif fox is not None and topic == "/events":
            fields = {k: v for k, v in body.items() if k not in ("event", "level")}
            msg = fox.log(self._epoch(t_ns), body["event"], body.get("level", "info"), **fields)
            self._add("/log", t_ns, msg.encode())


@dataclass(frozen=True)
class Record:
    """One message. `message`: a JSON channel's message ({} for others, whose bytes are `data`)."""

    topic: str
    log_time_ns: int
    message: dict
    data: bytes = b""
    schema: str = ""


def read_records(path: str | Path) -> tuple[list[Record], bool]:
    """Every message of a record file, in file order, and whether the file was complete.

    Reads record by record (no index needed), so a file cut off by a crash yields everything up
    to the cut and `complete` is False.
    """
    records: list[Record] = []
    complete = False
    with open(path, "rb") as f:
        reader = NonSeekingReader(f)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.message_encoding == "json":
                    records.append(Record(channel.topic, message.log_time, json.loads(message.data)))
                else:
                    name = schema.name if schema is not None else ""
                    records.append(Record(channel.topic, message.log_time, {}, bytes(message.data), name))
            complete = True
        except (McapError, EOFError, ValueError, struct.error):  # cut off mid-record
            complete = False
    return records, complete


def iter_topic(records: list[Record], topic: str) -> Iterator[dict]:
    return (r.message for r in records if r.topic == topic)
