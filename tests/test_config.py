import subprocess
import sys
from pathlib import Path

import pytest

from daemon.service.config import load_config, parse_config
from mk2spec.errors import InputError

PICKD = str(Path(sys.executable).with_name("pickd"))


def test_defaults_use_the_simulated_arm():
    cfg = parse_config({}, "x.toml")
    assert cfg.hal_backend == "sim" and cfg.rate_hz == 250.0 and cfg.profile_path is None


def test_backend_settings_and_overrides(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(
        '[hal]\nbackend = "sim"\n[hal.sim]\nwatchdog_s = 0.1\n[loop]\nrate_hz = 500\n'
        f'[record]\ndirectory = "{tmp_path}"\n'
    )
    cfg = load_config(path)
    assert cfg.hal_settings == {"watchdog_s": 0.1} and cfg.rate_hz == 500.0 and cfg.record_dir == tmp_path


@pytest.mark.parametrize(
    "data, message",
    [
        (
            {"loop": {"rate": 250}},
            r"loop.rate: unknown key \(known: rate_hz, span_s, max_consecutive_overruns, realtime_priority, "
            r"dead_after_s, lock_memory, cpu\)",
        ),
        ({"loop": {"cpu": "fast"}}, r"loop.cpu: expected \"auto\", \"none\" or a CPU number, got 'fast'"),
        ({"loop": {"cpu": 4096}}, r"loop.cpu: CPU 4096 is not one pickd may run on \(allowed: "),
        ({"planner": {"nice": -5}}, r"planner.nice: expected 0 \(the default\) to 19, got -5"),
        (
            {"planner": {"optimize_rounds": -1}},
            r"planner.optimize_rounds: expected 0 \(the first answer only\) to 1000, got -1",
        ),
        (
            {"planner": {"budget_s": 3.0, "wall_limit_s": 1.0}},
            r"planner.wall_limit_s: 1 s is below planner.budget_s 3 s",
        ),
        ({"loop": {"lock_memory": "yes"}}, r"loop.lock_memory: expected bool, got 'yes'"),
        ({"loop": {"rate_hz": "fast"}}, r"loop.rate_hz: expected int or float, got 'fast'"),
        ({"loop": {"rate_hz": 0}}, r"loop.rate_hz: expected a value > 0, got 0"),
        ({"hal": {"backend": "canbus"}}, r"hal.backend: unknown backend 'canbus' \(known: canopen, mk2, sim\)"),
        ({"robot": {"profile": "/nope/mk3.toml"}}, r"robot.profile: file /nope/mk3.toml does not exist"),
        ({"planer": {}}, r"unknown section\(s\) planer"),
        ({"loop": {"realtime_priority": 120}}, r"loop.realtime_priority: expected 0 \(normal\) to 99, got 120"),
        ({"viz": {"port": 70000}}, r"viz.port: expected 0 \(any free port\) to 65535, got 70000"),
        ({"viz": {"enabled": 1}}, r"viz.enabled: expected bool, got 1"),
        ({"viz": {"rate_hz": 500}}, r"viz.rate_hz: 500 Hz is above loop.rate_hz 250 Hz"),
        ({"viz": {"bind": "0.0.0.0"}}, r"viz.bind: unknown key \(known: enabled, host, port, rate_hz\)"),
    ],
)
def test_errors_name_the_key_and_value(data, message):
    with pytest.raises(InputError, match=message):
        parse_config(data, "pickd.toml")


def test_check_config_exit_codes(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text("[planner]\nmargin_m = 0.02\n")
    r = subprocess.run([PICKD, "--config", str(good), "--check-config"], capture_output=True, text=True)
    assert r.returncode == 0 and "is valid" in r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nmargin_m = -1\n")
    r = subprocess.run([PICKD, "--config", str(bad), "--check-config"], capture_output=True, text=True)
    assert r.returncode == 2 and "planner.margin_m: expected a value > 0, got -1" in r.stderr


def test_a_bad_backend_setting_stops_pickd_before_anything_moves(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[hal.sim]\nwatchdog = 1\n")
    r = subprocess.run(
        [
            PICKD,
            "--config",
            str(cfg),
            "--socket",
            str(tmp_path / "s"),
            "--record-dir",
            str(tmp_path),
            "--state-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "hal.sim: unknown setting(s) watchdog" in r.stderr
    assert not (tmp_path / "s").exists()
    r = subprocess.run([PICKD, "--config", str(cfg), "--check-config"], capture_output=True, text=True)
    assert r.returncode == 2 and "hal.sim: unknown setting(s) watchdog" in r.stderr


def test_a_missing_serial_device_is_an_error_before_anything_moves(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "/dev/ttyUSB97"\n[loop]\nrate_hz = 200\n')
    r = subprocess.run([PICKD, "--config", str(cfg), "--check-config"], capture_output=True, text=True)
    assert r.returncode == 2 and "hal.mk2.url: serial device /dev/ttyUSB97 does not exist" in r.stderr


@pytest.mark.parametrize(
    "settings, message",
    [
        ('mode = "program"\npol_hz = 5', "hal.mk2: unknown setting(s) pol_hz for mode 'program' (known: baud, "),
        ("poll_hz = 5", "hal.mk2: unknown setting(s) poll_hz for mode 'stream'"),  # a program-mode key
        ('mode = "programme"', "hal.mk2.mode: 'programme' is not 'stream' or 'program'"),
        (
            'mode = "program"\nbaud = 9600\npoll_hz = 50',
            "hal.mk2.poll_hz: 50 Hz needs more than 9600 baud carries (7.1 Hz",
        ),
        ('mode = "program"\nhost_watchdog_s = 0.05', "hal.mk2.host_watchdog_s: expected 0.1 to 5.0 s, got 0.05"),
    ],
)
def test_serial_settings_are_checked_by_mode(tmp_path, settings, message):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "/dev/null"\n{settings}\n[loop]\nrate_hz = 200\n')
    r = subprocess.run([PICKD, "--config", str(cfg), "--check-config"], capture_output=True, text=True)
    assert r.returncode == 2 and message in r.stderr, r.stderr


@pytest.mark.parametrize(
    ("cycle", "message"),
    [
        ({"detach": "yank"}, r"t\.toml: cycle\.detach: 'yank' is not one of twist, pull"),
        ({"standoff_m": -1}, r"t\.toml: cycle\.standoff_m: expected a number in \(0, 0\.5\], got -1"),
        ({"grasp_attempts": 0}, r"t\.toml: cycle\.grasp_attempts: expected a value > 0, got 0"),
        ({"pull_m": 0.1}, r"t\.toml: cycle\.pull_m: 0\.1 m must be less than standoff_m 0\.08 m"),
        ({"reach_m": 1}, r"t\.toml: cycle\.reach_m: unknown key \(known: standoff_m, tcp_tolerance_m, detach"),
        ({"straight_m": 0.1}, r"t\.toml: cycle\.straight_m: 0\.1 m must be at most standoff_m 0\.08 m"),
        ({"straight_m": 0}, r"t\.toml: cycle\.straight_m: expected a number in \(0, 0\.5\], got 0"),
        ({"flow": "yes"}, r"t\.toml: cycle\.flow: "),
    ],
)
def test_bad_cycle_settings_name_the_key(cycle, message):
    with pytest.raises(InputError, match=message):
        parse_config({"cycle": cycle}, "t.toml")


def test_cycle_settings_reach_the_cycle():
    cfg = parse_config({"cycle": {"standoff_m": 0.1, "detach": "twist", "grasp_attempts": 3}}, "t.toml")
    assert cfg.cycle == {"standoff_m": 0.1, "detach": "twist"} and cfg.grasp_attempts == 3
    stopping = parse_config({"cycle": {"flow": False, "straight_m": 0.04}}, "t.toml")
    assert stopping.cycle == {"flow": False, "straight_m": 0.04}
