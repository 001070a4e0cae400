import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.writer import Writer

from daemon.cli.logtools import summarize
from daemon.core.pick import FruitTarget
from daemon.core.scene import default_scene
from daemon.runtime.record import SCHEMAS, iter_topic, read_records
from mk2spec.robot import default_profile
from mk2spec.robot.kinematics import Kinematics
from tests.support.rig import SimRig
from tests.support.tf_chain import chain

PROFILE = default_profile()
FOXGLOVE = {"/tf": FrameTransforms, "/scene": SceneUpdate, "/cloud": PointCloud, "/log": Log}

PICKCTL = str(Path(sys.executable).with_name("pickctl"))


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    rig = SimRig(tmp_path_factory.mktemp("records"))
    try:
        stored = rig.sup.plan(FruitTarget("tomato-1"))
        rig.sup.execute(stored.plan_id)
        path = Path(rig.wait_result().record)
        rig.wait(lambda: read_records(path)[1])
        return path, rig.sup.last_result
    finally:
        rig.close()


def test_channels_schemas_and_counts_through_the_mcap_index(record):
    path, result = record
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        counts = {t: summary.statistics.channel_message_counts.get(ch.id, 0) for t, ch in topics.items()}
        assert set(topics) == set(SCHEMAS) | set(FOXGLOVE)
        for t, ch in topics.items():
            schema = summary.schemas[ch.schema_id]
            if t in FOXGLOVE:
                assert ch.message_encoding == "protobuf" and schema.encoding == "protobuf"
                assert schema.name == f"foxglove.{FOXGLOVE[t].__name__}"
            else:
                assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
                assert json.loads(schema.data)["title"] == SCHEMAS[t]["title"]
        first = next(reader.iter_messages(topics=["/joint_states"]))
        offset = int(next(m for m in reader.iter_metadata() if m.name == "pickd").metadata["epoch_offset_ns"])
    assert counts["/setpoints"] == counts["/joint_states"] == counts["/tf"] and counts["/plan"] == 1
    assert counts["/scene"] == 1 and counts["/cloud"] == 0 and counts["/log"] == counts["/events"] > 0  # no clouds
    msg = json.loads(first[2].data)
    assert set(msg) >= {"t_ns", "position_deg", "velocity_deg_s", "counts", "in_position"}
    # log_time is the epoch clock: the monotonic stamp plus the record's one offset
    assert first[2].log_time == msg["t_ns"] + offset
    assert abs(first[2].log_time - time.time_ns()) < 3600e9


def test_tf_carries_every_link_frame_of_every_joint_state(record):
    """Decoded with Foxglove's own protobuf schema: composing /tf gives our forward kinematics."""
    path, _ = record
    records, _ = read_records(path)
    states = list(iter_topic(records, "/joint_states"))
    tfs = [r for r in records if r.topic == "/tf"]
    assert len(tfs) == len(states) and all(r.schema == "foxglove.FrameTransforms" for r in tfs)
    kin = Kinematics(PROFILE)
    for k in range(0, len(states), max(1, len(states) // 25)):
        msg = FrameTransforms.FromString(tfs[k].data)
        names = [(t.parent_frame_id, t.child_frame_id) for t in msg.transforms]
        assert names == [("base_link", "link1"), *[(f"link{i}", f"link{i + 1}") for i in range(1, 5)], ("link5", "tcp")]
        assert msg.transforms[0].timestamp.ToNanoseconds() == tfs[k].log_time_ns
        q_rad = np.radians(states[k]["position_deg"])
        want_rot, want_pos = kin.frames(q_rad)
        frames = chain(msg)
        for i, (rot, pos) in enumerate(frames[:-1]):
            # the JSON state is rounded to 1e-7 deg: ~2e-9 m over the arm's reach
            assert np.abs(pos - want_pos[0, i + 1]).max() < 1e-8 and np.abs(rot - want_rot[0, i + 1]).max() < 1e-8
        tcp = frames[-1][1]
        assert np.abs(tcp - kin.tcp(q_rad)[0][0]).max() < 1e-8


def test_scene_and_log_in_foxglove_s_schemas(record):
    path, _ = record
    records, _ = read_records(path)
    (scene_rec,) = [r for r in records if r.topic == "/scene"]
    update = SceneUpdate.FromString(scene_rec.data)
    ids = {e.id: e for e in update.entities}
    scene = default_scene()
    want = {f"plant/{p.name}" for p in scene.prisms} | {f"box/{b.name}" for b in scene.boxes}
    want |= {f"fruit/{f.name}" for f in scene.fruits} | {"crate"}
    want |= {f"arm/{k}/{c.name}" for k, c in enumerate(PROFILE.capsules)}
    assert set(ids) == want
    for f in scene.fruits:
        (sphere,) = ids[f"fruit/{f.name}"].spheres
        assert sphere.size.x == pytest.approx(2 * f.radius_m)
        assert [sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z] == pytest.approx(f.position_m)
    for k, c in enumerate(PROFILE.capsules):
        e = ids[f"arm/{k}/{c.name}"]
        assert e.frame_locked and e.frame_id == ("base_link" if c.frame == 0 else f"link{c.frame}")
        assert e.cylinders[0].size.z == pytest.approx(c.length_m) and e.cylinders[0].size.x == pytest.approx(
            2 * c.radius_m
        )
    for p in scene.prisms:  # the prism's faces: 2 (n - 2) cap triangles and 2 n side triangles
        n = len(p.polygon_m)
        assert len(ids[f"plant/{p.name}"].triangles[0].points) == 3 * (2 * (n - 2) + 2 * n)
    logs = [Log.FromString(r.data) for r in records if r.topic == "/log"]
    events = list(iter_topic(records, "/events"))
    assert [m.message.split()[0] for m in logs] == [e["event"] for e in events]
    assert all(m.name == "pickd" and m.level == Log.INFO for m in logs if "level=" not in m.message)


def test_summary_and_plot_read_a_record_of_the_old_format(record, tmp_path):
    """Before the Foxglove channels: JSON only, log_time the monotonic stamp."""
    path, result = record
    records, _ = read_records(path)
    old = tmp_path / "old.mcap"
    with open(old, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="pickd")
        ids = {}
        for topic, schema in SCHEMAS.items():
            sid = w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
            ids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for r in records:
            if r.topic in ids:
                t = r.message["t_ns"]
                w.add_message(ids[r.topic], log_time=t, publish_time=t, data=json.dumps(r.message).encode())
        w.finish()
    s, new = summarize(old), summarize(path)
    assert s["complete"] and s["outcome"] == "done" and s["measured_s"] == pytest.approx(result.measured_s)
    assert s["duration_s"] == pytest.approx(new["duration_s"], abs=1e-6) and "/tf" not in s["channels"]
    r = subprocess.run(
        [PICKCTL, "log", "plot", str(old), "-o", str(tmp_path / "old.png")], capture_output=True, text=True
    )
    assert r.returncode == 0 and (tmp_path / "old.png").stat().st_size > 10_000, r.stderr


def test_setpoints_are_the_computed_motion(record):
    path, result = record
    records, complete = read_records(path)
    plan = next(iter_topic(records, "/plan"))
    sp = list(iter_topic(records, "/setpoints"))
    assert np.allclose(sp[0]["position_deg"], plan["waypoints_deg"][0], atol=1e-6)
    assert np.allclose(sp[-1]["position_deg"], plan["waypoints_deg"][-1], atol=1e-6)
    t = np.array([m["t_ns"] for m in sp])
    assert np.all(np.diff(t) == 4_000_000)  # one per tick on the simulated clock


def test_a_file_cut_anywhere_reads_back_up_to_the_cut(record, tmp_path):
    path, _ = record
    data = path.read_bytes()
    full, _ = read_records(path)
    previous = -1
    for frac in (0.05, 0.3, 0.5, 0.77, 0.93):
        cut = tmp_path / f"cut-{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        records, complete = read_records(cut)
        assert not complete
        assert previous <= len(records) < len(full)
        assert [r.message for r in records] == [r.message for r in full[: len(records)]]
        previous = len(records)
    assert previous > 0.8 * len(full)


def test_log_summary_and_plot(record, tmp_path):
    path, result = record
    s = summarize(path)
    assert s["complete"] and s["faults"] == [] and s["outcome"] == "done"
    assert s["measured_s"] == pytest.approx(result.measured_s)
    r = subprocess.run([PICKCTL, "log", "summary", str(path)], capture_output=True, text=True)
    assert r.returncode == 0 and "plan p1 (smooth): computed" in r.stdout and "faults: none" in r.stdout
    out = tmp_path / "fig.png"
    r = subprocess.run([PICKCTL, "log", "plot", str(path), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and img.shape[0] > 400 and img.shape[1] > 600
    r = subprocess.run([PICKCTL, "log", "summary", str(tmp_path / "missing.mcap")], capture_output=True, text=True)
    assert r.returncode == 2 and "no such file" in r.stderr


def test_a_message_that_cannot_be_encoded_is_an_error_in_the_record_which_goes_on(tmp_path):
    """A bug's event (a value JSON cannot hold) once killed the writer's thread and the rest of
    the run's record with it; now it is a record_error event and the messages after it are kept."""
    from daemon.runtime.record import RunRecorder

    rec = RunRecorder(tmp_path / "r.mcap", {"plan_id": "p1"})
    rec.event(1_000, "fine", "info", n=1)
    rec.event(2_000, "broken", "info", what={1, 2})  # a set: not JSON
    rec.event(3_000, "after", "info", n=3)
    rec.close()
    records, complete = read_records(tmp_path / "r.mcap")
    assert complete
    events = [m["event"] for m in iter_topic(records, "/events")]
    assert events == ["fine", "record_error", "after"], events
    error = next(m for m in iter_topic(records, "/events") if m["event"] == "record_error")
    assert error["topic"] == "/events" and "not JSON serializable" in error["error"]
    assert rec.unwritable == 1
