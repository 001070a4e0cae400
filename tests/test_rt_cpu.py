"""The real-time side on a CPU of its own (`[loop] cpu`, daemon/rt/cpus.py): the setting's errors,
and a real pickd whose processes and threads are where the setting puts them (read back from
/proc, not from pickd's word)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.rt.cpus import real_time_cpu
from tests.support.processes import DaemonProcess

pytestmark = pytest.mark.realtime

CPUS = os.sched_getaffinity(0)


def test_auto_takes_the_last_cpu_and_leaves_one_cpu_alone():
    assert real_time_cpu("auto", {0, 1, 2, 3}) == 3
    assert real_time_cpu("auto", {2, 5}) == 5
    assert real_time_cpu("auto", {0}) is None  # one CPU: nothing to keep apart
    assert real_time_cpu("none", {0, 1}) is None
    assert real_time_cpu(0, {0, 1}) == 0


@pytest.mark.parametrize(
    "setting, allowed, message",
    [
        (7, {0, 1}, "loop.cpu: CPU 7 is not one pickd may run on (allowed: 0, 1)"),
        (0, {0}, "loop.cpu: CPU 0 would leave no CPU for the rest of pickd (allowed: 0)"),
        ("fast", {0, 1}, 'loop.cpu: expected "auto", "none" or a CPU number, got \'fast\''),
        (True, {0, 1}, 'loop.cpu: expected "auto", "none" or a CPU number, got True'),
    ],
)
def test_a_bad_setting_names_the_field_the_value_and_the_cpus(setting, allowed, message):
    with pytest.raises(ValueError) as exc:
        real_time_cpu(setting, allowed)
    assert str(exc.value) == message


def test_pickd_refuses_a_cpu_it_may_not_run_on(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[loop]\ncpu = {max(CPUS) + 8}\n")
    r = subprocess.run(
        [sys.executable, "-m", "daemon.service.pickd", "--config", str(cfg), "--check-config"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert f"loop.cpu: CPU {max(CPUS) + 8} is not one pickd may run on" in r.stderr


def _allowed(pid: int) -> dict[int, set[int]]:
    """Every thread of `pid` and the CPUs it may run on, from /proc."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = os.sched_getaffinity(int(tid))
        except OSError:
            pass
    return out


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()


@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs to keep apart")
def test_the_real_time_side_runs_on_its_cpu_and_the_rest_of_pickd_off_it(tmp_path):
    rt_cpu = max(CPUS)
    d = DaemonProcess(tmp_path)  # the default: cpu = "auto"
    try:
        with d.client() as c:
            loop = c.call("status")["loop"]
            c.call("plan", to_fruit="tomato-2")  # the planning worker has run
        assert loop["cpus"] == [rt_cpu]
        rt = d.rt_pid()
        assert set(map(frozenset, _allowed(rt).values())) == {frozenset({rt_cpu})}
        main = d.proc.pid
        assert all(rt_cpu not in cpus for cpus in _allowed(main).values())  # every thread of pickd's main process
        kids = {p: _cmdline(p) for p in _children(main)}
        sims = [p for p, cmd in kids.items() if "firmware_sim.fieldbus" in cmd]
        others = [p for p, cmd in kids.items() if p != rt and "firmware_sim" not in cmd]
        assert len(sims) == 1 and os.sched_getaffinity(sims[0]) == {rt_cpu}
        assert others, kids  # the planning worker
        for p in others:
            assert all(rt_cpu not in cpus for cpus in _allowed(p).values()), (p, kids[p])
    finally:
        d.stop()


@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs")
def test_cpu_none_leaves_the_placement_to_the_kernel(tmp_path):
    d = DaemonProcess(tmp_path, config='[loop]\ncpu = "none"\n')
    try:
        with d.client() as c:
            assert c.call("status")["loop"]["cpus"] == sorted(CPUS)
        assert os.sched_getaffinity(d.rt_pid()) == CPUS
    finally:
        d.stop()


@pytest.mark.long
@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs")
def test_a_pickd_started_and_stopped_beside_a_running_one_never_faults_it(tmp_path):
    """Two pickds (sim backend) on one machine: both real-time processes and both simulated
    controllers run at SCHED_FIFO on the same CPU. The second one's start and stop must not
    starve the first: each process does its slow start at normal priority and goes back to it
    before its teardown. (A process's exit at SCHED_FIFO held that CPU from the first one's
    simulated controller: 'no state from the simulated controller for 0.302 s' in 1 of 5 stops,
    in each of two campaigns; 0 in 26 since.)"""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = DaemonProcess(tmp_path / "a")
    try:
        for _ in range(4):
            b = DaemonProcess(tmp_path / "b")
            with b.client() as c:
                assert c.call("status")["state"] == "IDLE"
            assert b.stop() == 0
        with a.client() as c:
            st = c.call("status")
        faults = [e for e in a.log_events() if e.get("event") in ("fault", "start_failed", "rt_died")]
        assert st["state"] == "IDLE" and not faults, (st["state"], faults)
        assert st["loop"]["cpus"] == [max(CPUS)], st["loop"]
    finally:
        a.stop()
