import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.cli.logtools import summarize
from daemon.core.pick import FruitTarget
from daemon.runtime.record import SCHEMAS, iter_topic, read_records
from tests.rig import SimRig

PICKCTL = str(Path(sys.executable).with_name("pickctl"))


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    rig = SimRig(tmp_path_factory.mktemp("records"))
    try:
        stored = rig.sup.plan(FruitTarget("tomato-1"))
        rig.sup.execute(stored.plan_id)
        rig.wait(lambda: rig.sup.run is None)
        path = Path(rig.sup.last_result.record)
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
        assert set(topics) == set(SCHEMAS)
        for t, ch in topics.items():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == SCHEMAS[t]["title"]
        first = next(reader.iter_messages(topics=["/joint_states"]))
    assert counts["/setpoints"] == counts["/joint_states"] and counts["/plan"] == 1
    msg = json.loads(first[2].data)
    assert set(msg) >= {"t_ns", "position_deg", "velocity_deg_s", "counts", "in_position"}
    assert first[2].log_time == msg["t_ns"]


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
