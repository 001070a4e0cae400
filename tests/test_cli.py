import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dense_min_distance

PICKCTL = str(Path(sys.executable).with_name("pickctl"))


def run(*args, timeout=60):
    return subprocess.run([PICKCTL, *args], capture_output=True, text=True, timeout=timeout)


def test_plan_json_on_the_default_scene(planner):
    r = run("plan", "--to-fruit", "tomato-1", "--json", "--motion", "stops")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["motion"] == "stops"
    path = np.radians(out["waypoints_deg"])
    d, where = dense_min_distance(planner.world, path, step_deg=0.1)
    assert d >= planner.validator.certified_m - 1e-6, where
    assert out["waypoints_deg"][0] == [0.0, -90.0, 90.0, 90.0, 0.0]
    assert len(out["segments"]) == len(out["waypoints_deg"]) - 1
    for seg in out["segments"]:
        assert seg["profile"] in {"bang-bang", "bang-off-bang", "line-limited"}
        assert 1 <= seg["limiting_joint"] <= 5
    total = sum(s["duration_s"] for s in out["segments"]) + 0.2 * (len(out["segments"]) - 1)
    assert out["motion_time_s"] == pytest.approx(total)
    assert 0 < out["planning_time_s"] < out["motion_time_s"]
    assert 0 < out["timing_time_s"] < 0.01


def test_plan_json_smooth_by_default_with_its_samples(planner):
    r = run("plan", "--to-fruit", "tomato-1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["motion"] == "smooth" and len(out["segments"]) == 1 and out["segments"][0]["profile"] == "smooth"
    traj = out["trajectory"]
    q = np.radians(traj["positions_deg"])
    assert traj["dt_s"] == 0.004 and len(q) in (
        int(out["motion_time_s"] / 0.004) + 1,
        int(out["motion_time_s"] / 0.004) + 2,
    )
    np.testing.assert_allclose(q[0], np.radians(out["waypoints_deg"][0]), atol=1e-9)
    np.testing.assert_allclose(q[-1], np.radians(out["waypoints_deg"][-1]), atol=1e-9)
    d, where = dense_min_distance(planner.world, q, step_deg=0.1)
    assert d >= planner.validator.certified_m - 1e-6, where
    stops = json.loads(run("plan", "--to-fruit", "tomato-1", "--json", "--motion", "stops").stdout)
    assert out["motion_time_s"] < stops["motion_time_s"]  # the same path, without its stop
    o = out["optimization"]  # what the rounds after the first answer bought
    assert o["rounds"] == len(o["best_motion_time_s"]) - 1 and o["best_motion_time_s"][-1] == out["motion_time_s"]
    assert o["first_motion_time_s"] == o["best_motion_time_s"][0] >= out["motion_time_s"]
    first = json.loads(run("plan", "--to-fruit", "tomato-1", "--json", "--optimize-rounds", "0").stdout)
    assert first["optimization"]["rounds"] == 0 and first["motion_time_s"] == o["first_motion_time_s"]


def test_plan_human_output():
    r = run("plan", "--from", "0,-90,90,90,0", "--to", "-20,-100,90,90,0")  # a free straight line
    assert r.returncode == 0, r.stderr
    assert "limiting joint 1  bang-bang" in r.stdout and "computation: planning" in r.stdout
    # Joint 1 moves 20 deg bang-bang at 290 deg/s^2: 2 sqrt(20 / 290) = 0.525 s (eq. 12).
    assert "motion time 0.525 s (1 segment(s), 0 intermediate stop(s)" in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--to", "200,0,0,0,0"], "goal joint 1 = 200.000 deg is outside [-152.5, 152.5] deg"),
        (["--to", "1,2,3"], "--to: expected 5 values, got 3"),
        (["--to-fruit", "kiwi"], "fruit 'kiwi' is not in scene 'greenhouse'"),
        (["--to-xyz", "2,0,0"], "is unreachable"),
        (["--to-fruit", "tomato-1", "--optimize-rounds", "-2"], "--optimize-rounds: expected a count >= 0, got -2"),
        (["--to-xyz", "0.75,-0.25,0"], "in collision in every arm configuration"),
        (
            ["--from", "0,0,0,180,0", "--to-fruit", "tomato-1"],
            "start [0.00, 0.00, 0.00, 180.00, 0.00] deg is in collision",
        ),
    ],
)
def test_bad_input_exits_2_with_the_reason(args, message):
    r = run("plan", *args)
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_scene_file_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[obstacle]]\nname = "p"\npolygon = [[0.6, 0], [0.7, 0]]\nz = [0, 1]\n')
    r = run("plan", "--scene", str(bad), "--to", "0,0,0,0,0")
    assert r.returncode == 2
    assert "obstacle[0] (p).polygon: a polygon needs at least 3 vertices, got 2" in r.stderr


def test_no_path_exits_3():
    r = run("plan", "--to-fruit", "tomato-1", "--budget", "0.000001")
    assert r.returncode == 3
    assert "no collision-free path within the budget" in r.stderr


def test_json_scene_file(tmp_path):
    scene = {
        "obstacle": [
            {"name": "post", "polygon": [[0.6, -0.05], [0.7, -0.05], [0.7, 0.05], [0.6, 0.05]], "z": [-0.5, 1.0]}
        ],
        "fruit": [{"name": "f", "position": [0.5, -0.3, 0.0]}],
    }
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene))
    r = run("plan", "--scene", str(path), "--to-fruit", "f", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scene"] == "s"


def test_scene_show_draws_the_scene_the_arm_and_the_tcp_path(tmp_path):
    import matplotlib.image

    out = tmp_path / "scene.png"
    r = run("scene", "show", "--to-fruit", "tomato-1", "-o", str(out))
    assert r.returncode == 0 and "wrote" in r.stdout, r.stderr
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 600 and img.shape[1] > 600
    rgb = img[..., :3].reshape(-1, 3)
    orange = np.all(np.abs(rgb - [1.0, 0.498, 0.055]) < 0.06, axis=1).sum()  # the goal pose (tab:orange)
    red = ((rgb[:, 0] > 0.6) & (rgb[:, 1] < 0.3) & (rgb[:, 2] < 0.3)).sum()  # the fruits
    assert orange > 200 and red > 50, (orange, red)
    bare = tmp_path / "bare.png"
    assert run("scene", "show", "-o", str(bare)).returncode == 0
    rgb = matplotlib.image.imread(bare)[..., :3].reshape(-1, 3)
    assert np.all(np.abs(rgb - [1.0, 0.498, 0.055]) < 0.06, axis=1).sum() < 20  # no goal drawn without a plan
    saved = tmp_path / "plan.json"
    saved.write_text(run("plan", "--to-fruit", "tomato-3", "--json").stdout)
    r = run("scene", "show", "--plan", str(saved), "-o", str(tmp_path / "saved.png"))
    assert r.returncode == 0, r.stderr
    rgb = matplotlib.image.imread(tmp_path / "saved.png")[..., :3].reshape(-1, 3)
    assert np.all(np.abs(rgb - [1.0, 0.498, 0.055]) < 0.06, axis=1).sum() > 200  # its goal drawn
    saved.write_text('{"waypoints_deg": [[0, 0]]}')
    r = run("scene", "show", "--plan", str(saved), "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "waypoints_deg with 5 angles per row" in r.stderr, r.stderr
    r = run("scene", "show", "--to-fruit", "banana", "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "banana" in r.stderr and "Traceback" not in r.stderr, r.stderr


def _pickctl_as_nobody(*args: str) -> tuple[int, str]:
    """pickctl's main() in a forked child that dropped root for nobody (uid/gid 65534, no extra
    groups): root opens any socket, and a fresh interpreter as nobody could not reach this one's
    installation under /root. The child has pickctl's modules loaded before it drops."""
    import os

    from daemon.cli import client, daemon_verbs, main  # noqa: F401 - loaded before the fork

    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        rc = 99
        try:
            sys.stderr = os.fdopen(write_fd, "w")
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            rc = main.main(list(args))
        finally:
            sys.stderr.flush()
            os._exit(rc)
    os.close(write_fd)
    with os.fdopen(read_fd) as f:
        err = f.read()
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), err


def test_a_user_outside_the_sockets_group_gets_one_line_naming_the_socket_and_group():
    """A real Unix socket, 0660, its group one the caller is not in: one line naming the socket,
    its group and how to join it, exit 1 (as for a daemon that is not there)."""
    import grp
    import os
    import shutil
    import socket
    import tempfile

    where = Path(tempfile.mkdtemp(prefix="pickd-perm-"))  # searchable by all, as /run/pickd is
    os.chmod(where, 0o755)
    path = where / "pickd.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    srv.listen(1)
    try:
        if os.geteuid() == 0:
            group = grp.getgrnam("root")
            os.chown(path, 0, group.gr_gid)
            os.chmod(path, 0o660)
            rc, err = _pickctl_as_nobody("status", "--socket", str(path))
        else:
            os.chmod(path, 0o000)
            group = grp.getgrgid(os.stat(path).st_gid)
            r = run("status", "--socket", str(path))
            rc, err = r.returncode, r.stderr
    finally:
        srv.close()
        shutil.rmtree(where)
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"may not open pickd's socket {path} (permission denied)" in lines[0]
    assert f"group {group.gr_name!r}" in lines[0] and "usermod -aG" in lines[0]
