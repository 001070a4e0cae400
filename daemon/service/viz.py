"""The live view: a Foxglove WebSocket server in pickd (foxglove-sdk), off unless `[viz] enabled`.

It publishes what the records carry, live: /tf (foxglove.FrameTransforms), /scene
(foxglove.SceneUpdate, again every `SCENE_EVERY_S` so a client that connects late sees it), /log
(foxglove.Log), /joint_states and /setpoints (the records' JSON). Open it in Foxglove with
"Open connection" -> ws://HOST:PORT.

It never touches the real-time loop: it lives in pickd's main process, and the supervisor's
pump thread only hands it a tick sample when one is due (`rate_hz`, a time check and a queue put);
a thread of its own builds the messages and the SDK's own threads (Rust, without the interpreter
lock) send them. A client too slow for the stream loses the oldest messages, never the loop's time.
"""

from __future__ import annotations

import queue
import threading
import time

import foxglove
from foxglove import channels as fch

from daemon.runtime import foxglove_msgs
from daemon.runtime.record import SCHEMAS, json_message, setpoint_body, state_body
from mk2spec.robot.frames import joint_origins
from mk2spec.robot.profile import RobotProfile

SCENE_EVERY_S = 2.0
QUEUE_MAX = 256  # samples waiting for the view's thread; beyond, new ones are dropped (counted)


class LiveView:
    def __init__(self, profile: RobotProfile, scene_of, host: str, port: int, rate_hz: float, log=None):
        """`scene_of`: a callable returning the current scene (it may change while pickd runs)."""
        self.profile, self.scene_of, self.log = profile, scene_of, log
        self.period_ns = int(1e9 / rate_hz)
        self._origins = joint_origins(profile)
        self._ctx = foxglove.Context()
        self.server = foxglove.start_server(name="pickd", host=host, port=port, context=self._ctx)
        self.port = self.server.port
        self._tf = fch.FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = fch.SceneUpdateChannel("/scene", context=self._ctx)
        self._log = fch.LogChannel("/log", context=self._ctx)
        self._json = {
            topic: foxglove.Channel(topic, schema=SCHEMAS[topic], context=self._ctx)
            for topic in ("/joint_states", "/setpoints")
        }
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_MAX)
        self._last_ns = 0
        self.dropped = 0
        self._offset_ns = time.time_ns() - time.monotonic_ns()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    # --- called by the supervisor: cheap, never blocking ------------------------------------------
    def sample(self, t_ns: int, seq: int, sp, st) -> None:
        if t_ns - self._last_ns < self.period_ns:
            return
        self._last_ns = t_ns
        self._put(("tick", t_ns, seq, sp, st))

    def event(self, t_ns: int, event: str, level: str, fields: dict) -> None:
        self._put(("event", t_ns, event, level, fields))

    def _put(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    # --- the view's thread ------------------------------------------------------------------------
    def _run(self) -> None:
        next_scene = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_scene:
                next_scene = time.monotonic() + SCENE_EVERY_S
                self._publish_scene()
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._publish(item)
            except Exception as exc:  # noqa: BLE001 - the view is optional: it must never take pickd down
                self.dropped += 1
                if self.log is not None:
                    self.log.warning("live_view_failed", error=f"{type(exc).__name__}: {exc}")

    def _publish_scene(self) -> None:
        t = time.time_ns()
        self._scene.log(foxglove_msgs.scene_update(self.scene_of(), self.profile, t), log_time=t)

    def _publish(self, item) -> None:
        if item[0] == "tick":
            _, t_ns, seq, sp, st = item
            t = t_ns + self._offset_ns
            if st is not None:
                tf = foxglove_msgs.frame_transforms(self.profile, st.position_rad, t, self._origins)
                self._tf.log(tf, log_time=t)
                self._json["/joint_states"].log(json_message(t_ns, state_body(seq, st)), log_time=t)
            if sp is not None:
                self._json["/setpoints"].log(json_message(t_ns, setpoint_body(seq, sp)), log_time=t)
        else:
            _, t_ns, event, level, fields = item
            t = t_ns + self._offset_ns
            self._log.log(foxglove_msgs.log(t, event, level, **fields), log_time=t)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
