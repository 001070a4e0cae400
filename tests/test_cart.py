"""On the cart: systemd unit, notify protocol, access control, shutdown and restarts."""

import grp
import json
import os
import pwd
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.cli.client import DaemonError, DaemonUnreachable
from daemon.rt.clock import MonotonicClock
from daemon.rt.loop import RealTimeLoop
from daemon.runtime.record import read_records
from daemon.service.notify import Notifier
from daemon.service.retention import prune_records
from tests.support.processes import DaemonProcess

pytestmark = pytest.mark.hil

REPO = Path(__file__).resolve().parent.parent


def ROOT_ONLY(test):  # noqa: N802 - a marker
    """Needs root to create users and groups: marked `root`, skipped for anyone else."""
    return pytest.mark.root(pytest.mark.skipif(os.geteuid() != 0, reason="needs root to create users and groups")(test))


class NotifySocket:
    """A real NOTIFY_SOCKET: a datagram socket that collects what pickd sends."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            for field in data.decode().split("\n"):
                self.messages.append((time.monotonic(), field))

    def fields(self, prefix: str) -> list[tuple[float, str]]:
        return [(t, m) for t, m in self.messages if m.startswith(prefix)]

    def close(self):
        self._stop.set()
        self._thread.join()
        self.sock.close()


def _wait(pred, timeout=15.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.02)


def test_unit_verifies_in_the_installed_layout(tmp_path):
    assert shutil.which("systemd-analyze"), "scripts/setup installs systemd"
    root = tmp_path / "root"
    r = subprocess.run(
        [
            str(REPO / "systemd" / "install.sh"),
            "--destdir",
            str(root),
            "--venv-from",
            str(Path(sys.executable).parent.parent),
            "--no-start",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    # The rest of a system for the verifier: systemd's own units and the binary ExecReload uses.
    shutil.copytree("/usr/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    (root / "bin").mkdir(exist_ok=True)
    shutil.copy2(shutil.which("kill"), root / "bin" / "kill")
    r = subprocess.run(["systemd-analyze", "verify", f"--root={root}", "pickd.service"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr
    # The sysusers snippet made the user, its groups and the serial port's group membership.
    passwd = (root / "etc/passwd").read_text()
    group = (root / "etc/group").read_text()
    assert "pickd:x:" in passwd and "/usr/sbin/nologin" in passwd.split("pickd:x:")[1].splitlines()[0]
    assert any(line.startswith("dialout:") and line.endswith("pickd") for line in group.splitlines())
    assert "pickd-operator:" in group
    unit = (REPO / "systemd/pickd.service").read_text()
    for setting in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "SupplementaryGroups=dialout",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "NoNewPrivileges=yes",
        "RuntimeDirectory=pickd",
        "StateDirectory=pickd",
        "LogsDirectory=pickd",
        "DevicePolicy=closed",
        "DeviceAllow=char-ttyUSB rw",
        "DeviceAllow=/dev/cpu_dma_latency rw",  # the real-time process's PM QoS request (daemon/rt/latency.py)
        "LimitRTPRIO=",
    ):
        assert setting in unit
    assert "PrivateDevices" not in unit  # it would hide the serial device


def test_ready_watchdog_status_and_stopping_on_a_real_notify_socket(tmp_path):
    notify = NotifySocket(tmp_path / "notify.sock")
    os.environ["NOTIFY_SOCKET"] = str(notify.path)
    os.environ["WATCHDOG_USEC"] = "200000"
    try:
        d = DaemonProcess(tmp_path)
    finally:
        del os.environ["NOTIFY_SOCKET"], os.environ["WATCHDOG_USEC"]
    try:
        _wait(lambda: notify.fields("READY=1"))
        assert "STATUS=IDLE" in [m for _, m in notify.messages]
        t_ready = notify.fields("READY=1")[0][0]
        time.sleep(1.0)
        pings = [t for t, _ in notify.fields("WATCHDOG=1") if t > t_ready]
        assert 5 <= len(pings) <= 16  # every WATCHDOG_USEC / 2 = 100 ms (a loaded machine delays some)
        assert np.median(np.diff(pings)) == pytest.approx(0.1, abs=0.04)
        r = d.pickctl("execute", "--to-fruit", "tomato-2", "--json")
        assert r.returncode == 0, r.stderr
        states = [m for _, m in notify.fields("STATUS=")]
        assert "STATUS=MOVING" in states and states[-1] == "STATUS=IDLE"
        os.kill(d.proc.pid, signal.SIGSTOP)  # the whole daemon stalls: no more pings
        time.sleep(0.1)
        n = len(notify.fields("WATCHDOG=1"))
        time.sleep(0.5)
        assert len(notify.fields("WATCHDOG=1")) == n
        os.kill(d.proc.pid, signal.SIGCONT)
        _wait(lambda: len(notify.fields("WATCHDOG=1")) > n)
    finally:
        assert d.stop() == 0
        notify.close()
    assert notify.fields("STOPPING=1")


def test_pings_come_from_the_loops_progress(tmp_path):
    """Only the loop's own ticks ping: a loop stuck in one tick stops them, and they resume."""
    notify = NotifySocket(tmp_path / "n.sock")
    notifier = Notifier({"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "100000"})
    stuck = threading.Event()
    released = threading.Event()

    def tick(now):
        if stuck.is_set():
            released.wait()
            stuck.clear()

    loop = RealTimeLoop(tick, 250.0, MonotonicClock(), heartbeat=notifier.loop_alive, max_consecutive_overruns=10**6)
    loop.start()
    try:
        time.sleep(0.5)
        before = len(notify.fields("WATCHDOG=1"))
        assert 5 <= before <= 13  # every 50 ms
        stuck.set()
        time.sleep(0.1)
        frozen = len(notify.fields("WATCHDOG=1"))
        time.sleep(0.4)
        assert len(notify.fields("WATCHDOG=1")) == frozen
        released.set()
        _wait(lambda: len(notify.fields("WATCHDOG=1")) > frozen, timeout=2)
    finally:
        released.set()
        loop.stop()
        notify.close()
    assert (
        Notifier(
            {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "100000", "WATCHDOG_PID": "1"}
        ).watchdog_interval_ns
        == 0
    )  # the watchdog is another process's


def _ensure_group(name):
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        subprocess.run(["groupadd", name], check=True)
        return grp.getgrnam(name).gr_gid


def _ensure_user(name, groups):
    try:
        pwd.getpwnam(name)
    except KeyError:
        subprocess.run(["useradd", "--no-create-home", "--shell", "/usr/sbin/nologin", name], check=True)
    subprocess.run(["usermod", "-a", "-G", ",".join(groups), name], check=True)
    return pwd.getpwnam(name)


# The other uid cannot run this venv (its interpreter may live under /root): it talks to the socket
# with the system's Python and the standard library, which is what any client of the API may do.
CLIENT = """
import json, socket, sys
s = socket.socket(socket.AF_UNIX)
try:
    s.connect(sys.argv[1])
except OSError as exc:
    print(json.dumps({"connect_error": exc.strerror})); sys.exit(0)
f = s.makefile("rwb")
out = []
for i, req in enumerate(json.loads(sys.argv[2])):
    f.write((json.dumps({"id": i, **req}) + "\\n").encode()); f.flush()
    out.append(json.loads(f.readline()))
print(json.dumps(out))
"""


def _as(user, groups, sock, requests):
    python = shutil.which("python3", path="/usr/bin:/bin")
    r = subprocess.run(
        [python, "-c", CLIENT, str(sock), json.dumps(requests)],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin"},
        user=user.pw_uid,
        group=user.pw_gid,
        extra_groups=groups,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@ROOT_ONLY
def test_a_second_uid_reads_status_but_is_refused_motion():
    viewers, operators = "pickd-test-viewers", "pickd-test-operators"
    viewers_gid = _ensure_group(viewers)
    operators_gid = _ensure_group(operators)
    user = _ensure_user("pickd-test-viewer", [viewers])
    work = Path(tempfile_dir())
    config = f'[server]\nsocket_group = "{viewers}"\npermitted_groups = ["{operators}"]\n'
    d = DaemonProcess(work, config=config)
    try:
        mode = os.stat(d.socket)
        assert stat.S_IMODE(mode.st_mode) == 0o660 and mode.st_gid == viewers_gid
        status, plan, execute, stop = _as(
            user,
            [viewers_gid],
            d.socket,
            [
                {"op": "status"},
                {"op": "plan", "to_fruit": "tomato-2"},
                {"op": "execute", "to_fruit": "tomato-2"},
                {"op": "stop"},
            ],
        )
        assert status["ok"] and status["result"]["state"] == "IDLE"
        assert plan["ok"]  # planning is read-only
        assert not execute["ok"] and execute["error"]["code"] == "forbidden"
        assert execute["error"]["message"] == (
            f"execute is only for root, pickd's own user and the groups "
            f"{operators}; uid {user.pw_uid} is in none of them"
        )
        assert stop["ok"]  # anyone who may connect may stop the arm
        assert d.pickctl("execute", "--to-fruit", "tomato-2").returncode == 0  # root may
        refusal = [e for e in d.log_events() if e.get("event") == "request_forbidden"]
        assert refusal and refusal[0]["uid"] == user.pw_uid and refusal[0]["op"] == "execute"
        # An operator (in the permitted group and the socket's group) may move the arm.
        operator = _ensure_user("pickd-test-operator", [viewers, operators])
        (home,) = _as(operator, [viewers_gid, operators_gid], d.socket, [{"op": "home"}])
        assert home["ok"], home
        # Someone outside the socket's group cannot connect at all.
        outsider = _ensure_user("pickd-test-outsider", [operators])
        assert _as(outsider, [operators_gid], d.socket, [{"op": "status"}]) == {"connect_error": "Permission denied"}
    finally:
        d.stop()
        shutil.rmtree(work, ignore_errors=True)


def tempfile_dir():
    import tempfile

    path = tempfile.mkdtemp(prefix="pickd-acl-")
    os.chmod(path, 0o755)  # other users must reach the socket inside
    return path


def test_sigterm_mid_motion_ends_at_rest_with_a_complete_record(tmp_path):
    d = DaemonProcess(tmp_path)
    r = d.pickctl("execute", "--to", "100,-60,60,90,0", "--no-wait")
    assert r.returncode == 0, r.stderr
    time.sleep(0.4)
    assert d.stop(signal.SIGTERM) == 0
    (path,) = list(d.records.glob("*.mcap"))
    records, complete = read_records(path)
    assert complete
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == len(records)
    events = [r.message for r in records if r.topic == "/events"]
    end = [e for e in events if e["event"] == "motion_end"]
    assert end and end[0]["outcome"] == "stopped"
    last = [r.message for r in records if r.topic == "/joint_states"][-1]
    assert np.max(np.abs(last["velocity_deg_s"])) < 0.6
    log = [e.get("event") for e in d.log_events()]
    assert "shutdown_stopping_arm" in log and log[-1] == "stopped"


def _admitted(d, within_s: float = 3.0):
    """A client, once the server has let go of the ones just closed (their handlers leave on their
    own thread): "too many clients" until then, never past `within_s`."""
    deadline = time.monotonic() + within_s
    while True:
        c = d.client()
        try:
            c.call("status")  # a refused client hears so at its first request
            return c
        except (DaemonError, DaemonUnreachable) as exc:  # the refusal, or the socket it closed
            c.close()
            refused = "too many clients" in str(exc) or isinstance(exc, DaemonUnreachable)
            if not refused or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def test_a_stalled_half_request_blocks_nobody_and_limits_hold(tmp_path):
    d = DaemonProcess(tmp_path, config="[server]\nmax_clients = 3\nidle_timeout_s = 2.0\n")
    try:
        stalled = socket.socket(socket.AF_UNIX)
        stalled.connect(str(d.socket))
        stalled.sendall(b'{"id": 1, "op": "sta')  # half a line, then nothing
        t0 = time.monotonic()
        with d.client() as c:
            assert c.call("status")["state"] == "IDLE"
        assert time.monotonic() - t0 < 1.5  # not held up until the stalled client's 2 s timeout
        extra = [_admitted(d) for _ in range(2)]  # 3 with the stalled one, each admitted and served
        for c in extra:
            assert c.call("status")["state"] == "IDLE"
        refused = socket.socket(socket.AF_UNIX)
        refused.connect(str(d.socket))
        refused.settimeout(5)
        assert json.loads(refused.makefile("rb").readline())["error"]["message"] == "too many clients"
        for c in extra:
            c.close()
        with _admitted(d) as c:  # an oversize line gets an error, not a hang
            c._file.write(b'{"id": 2, "op": "status", "pad": "' + b"x" * (1 << 20) + b'"}\n')
            c._file.flush()
            reply = json.loads(c._file.readline())
            assert reply["error"]["code"] == "too_large"
        stalled.settimeout(5)
        assert stalled.recv(10) == b""  # the idle timeout closed the stalled client
    finally:
        d.stop()


def test_after_a_crash_the_daemon_comes_up_in_fault_until_reset(tmp_path):
    d = DaemonProcess(tmp_path)
    d.stop(signal.SIGKILL)
    d2 = DaemonProcess(tmp_path)
    try:
        with d2.client() as c:
            st = c.call("status")
            assert st["state"] == "FAULT" and st["fault"].startswith("restarted after an unclean exit (pid ")
            assert c.request("execute", to_fruit="tomato-2")["error"]["code"] == "fault"
            assert c.call("reset")["reset"] is True
            assert c.call("status")["state"] == "IDLE"
    finally:
        assert d2.stop() == 0
    d3 = DaemonProcess(tmp_path)  # a clean exit leaves no marker
    try:
        with d3.client() as c:
            assert c.call("status")["state"] == "IDLE"
    finally:
        d3.stop()


def test_sighup_reloads_the_scene(tmp_path):
    scene = tmp_path / "row.toml"
    scene.write_text('name = "row-1"\n[[fruit]]\nname = "f1"\nposition = [0.5, -0.3, 0.0]\n')
    cfg = f'[scene]\nfile = "{scene}"\n[planner]\nmargin_m = 0.01\n'
    d = DaemonProcess(tmp_path, config=cfg)
    try:
        with d.client() as c:
            assert c.call("status")["scene"]["name"] == "row-1"
        scene.write_text('name = "row-2"\n[[fruit]]\nname = "f2"\nposition = [0.5, 0.3, 0.0]\n')
        d.proc.send_signal(signal.SIGHUP)
        with d.client() as c:
            _wait(lambda: c.call("status")["scene"]["name"] == "row-2")
            assert c.call("status")["scene"] == {"name": "row-2", "version": 2, "fruits": ["f2"]}
    finally:
        assert d.stop() == 0
    assert any(e.get("event") == "reloaded" for e in d.log_events())


def test_retention_deletes_old_and_surplus_records(tmp_path):
    now = time.time()
    for i in range(6):
        p = tmp_path / f"r{i}.mcap"
        p.write_bytes(b"x")
        os.utime(p, (now - i * 86400, now - i * 86400))
    (tmp_path / "keep.txt").write_text("not a record")
    deleted = prune_records(tmp_path, keep_days=3.5, max_files=2, now_s=now)
    assert sorted(p.name for p in deleted) == ["r2.mcap", "r3.mcap", "r4.mcap", "r5.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt", "r0.mcap", "r1.mcap"]
