"""The wheel: built from the checkout, installed on its own, `pickctl plan` runs from it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.packaging

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.long
def test_a_wheel_installs_and_plans_on_its_own(tmp_path):
    src = tmp_path / "src"  # a copy: setuptools writes build/ beside the sources it builds
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis"
        ),
    )
    out = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path / "dist"), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("pickd-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in (
        "mk2spec/robot/mk2.toml",
        "daemon/core/scenes/greenhouse.toml",
        "daemon/rt/process.py",
        "daemon/service/pickd.py",
        "daemon/cli/main.py",
        "hal/sim/fieldbus.py",
        "firmware_sim/fieldbus.py",
        "mk2spec/model.py",
    ):
        assert needed in names, needed
    assert not any(n.startswith(("tests/", "bench/")) for n in names)
    target = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    env = dict(os.environ, PYTHONPATH=str(target))  # the installed wheel first; its dependencies from this venv
    where = subprocess.run(
        [sys.executable, "-c", "import daemon, mk2spec; print(daemon.__file__, mk2spec.__file__)"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert where.count(str(target)) == 2, where
    r = subprocess.run(
        [str(target / "bin" / "pickctl"), "plan", "--to-fruit", "tomato-1", "--json"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)
    assert plan["motion_time_s"] > 0.5 and len(plan["waypoints_deg"]) >= 2
