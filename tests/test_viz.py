"""The live view: pickd's Foxglove WebSocket server, reached by a real WebSocket client."""

import asyncio
import json
import re
import struct
import time

import numpy as np
import pytest
import websockets
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from mk2spec.robot import default_profile
from mk2spec.robot.kinematics import Kinematics
from tests.support.processes import DaemonProcess
from tests.support.tf_chain import chain

pytestmark = pytest.mark.hil

PROFILE = default_profile()


def _port(d: DaemonProcess) -> int:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", d.log_path.read_text())
        if m:
            return int(m.group(1))
        time.sleep(0.05)
    raise AssertionError("pickd did not log the live view's address: " + d.log_path.read_text()[-2000:])


def _tcp_of(msg: FrameTransforms) -> np.ndarray:
    return chain(msg)[-1][1]


async def _watch(port: int, d: DaemonProcess) -> dict:
    got: dict = {"tf": [], "scene": [], "log": []}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        channels = {}
        while "/tf" not in channels:
            m = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if m["op"] == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
        got["advertised"] = {t: c["schemaName"] for t, c in channels.items()}
        subs = {1: "tf", 2: "scene", 3: "log"}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": k, "channelId": channels[f"/{v}"]["id"]} for k, v in subs.items()],
                }
            )
        )
        moved = False
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (got["scene"] and len(got["tf"]) > 60 and got["log"]):
            m = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(m, bytes) and m[0] == 1:
                sub, t_ns = struct.unpack_from("<IQ", m, 1)
                kind = {"tf": FrameTransforms, "scene": SceneUpdate, "log": Log}[subs[sub]]
                got[subs[sub]].append((t_ns, kind.FromString(m[13:])))
            if len(got["tf"]) > 10 and not moved:
                moved = True
                r = await asyncio.to_thread(d.pickctl, "execute", "--to-fruit", "tomato-2", "--json")
                got["result"] = json.loads(r.stdout)
    return got


def test_a_websocket_client_receives_tf_scene_and_log_live(tmp_path):
    d = DaemonProcess(tmp_path, config="[viz]\nenabled = true\nport = 0\nrate_hz = 50\n")
    try:
        got = asyncio.run(_watch(_port(d), d))
        with d.client() as c:
            home_deg = c.call("status")["position_deg"]
    finally:
        d.stop()
    assert got["advertised"]["/tf"] == "foxglove.FrameTransforms"
    assert got["advertised"]["/scene"] == "foxglove.SceneUpdate" and got["advertised"]["/log"] == "foxglove.Log"
    assert got["result"]["outcome"] == "done"
    tf = got["tf"]
    assert [t.child_frame_id for t in tf[0][1].transforms] == ["link1", "link2", "link3", "link4", "link5", "tcp"]
    assert abs(tf[0][0] - time.time_ns()) < 600e9  # epoch stamps
    # at 50 Hz of a 250 Hz loop: every 20 ms (the view takes one sample per period, never more)
    gaps_ms = np.diff([t for t, _ in tf]) * 1e-6
    assert 19.0 <= np.median(gaps_ms) <= 25.0, gaps_ms
    # the arm moved under the client's eyes: the TCP of the last /tf is the arm's, not home's
    kin = Kinematics(PROFILE)
    tcp_first, tcp_last = _tcp_of(tf[0][1]), _tcp_of(tf[-1][1])
    assert np.linalg.norm(tcp_first - kin.tcp(PROFILE.home_rad)[0][0]) < 1e-3
    assert np.linalg.norm(tcp_last - tcp_first) > 0.01
    assert np.linalg.norm(tcp_last - kin.tcp(np.radians(home_deg))[0][0]) < 2e-3
    assert any(e.id == "fruit/tomato-2" for _, s in got["scene"] for e in s.entities)
    assert any(m.message.startswith("state ") for _, m in got["log"])


def test_a_busy_port_is_a_one_line_start_error(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        try:
            DaemonProcess(tmp_path, config=f"[viz]\nenabled = true\nport = {port}\n")
        except RuntimeError as exc:
            text = str(exc)
        else:
            raise AssertionError("pickd started on a port in use")
    assert f"viz: cannot serve on 127.0.0.1:{port}" in text and "Traceback" not in text, text
