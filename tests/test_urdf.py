"""The robot profile as URDF: loaded by yourdfpy, its forward kinematics is ours; its capsules are ours."""

import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from mk2spec.robot import default_profile
from mk2spec.robot.kinematics import Kinematics
from mk2spec.robot.urdf import urdf

PICKCTL = str(Path(sys.executable).with_name("pickctl"))
PROFILE = default_profile()


@pytest.fixture(scope="module")
def model():
    return yourdfpy.URDF.load(io.StringIO(urdf(PROFILE)), load_meshes=False, build_collision_scene_graph=False)


def test_links_joints_and_limits_are_the_profile_s(model):
    assert set(model.link_map) == {"base_link", "link1", "link2", "link3", "link4", "link5", "tcp"}
    assert model.actuated_joint_names == [f"joint{i}" for i in range(1, 6)]
    for i, name in enumerate(model.actuated_joint_names):
        j = model.joint_map[name]
        assert j.type == "revolute" and j.child == f"link{i + 1}"
        assert j.parent == ("base_link" if i == 0 else f"link{i}")
        assert j.limit.lower == PROFILE.position_min_rad[i] and j.limit.upper == PROFILE.position_max_rad[i]
        assert j.limit.velocity == PROFILE.velocity_max_rad_s[i] and j.limit.effort == PROFILE.effort_max_nm[i]
    assert model.joint_map["tcp_joint"].type == "fixed"


def test_forward_kinematics_agrees_with_ours_at_random_configurations(model):
    kin = Kinematics(PROFILE)
    rng = np.random.default_rng(17)
    worst = 0.0
    for _ in range(300):
        q = rng.uniform(PROFILE.position_min_rad, PROFILE.position_max_rad)
        model.update_cfg(q)
        rot, pos = kin.frames(q)
        for i in range(1, PROFILE.dof + 1):
            t = model.get_transform(f"link{i}", "base_link")
            worst = max(worst, np.abs(t[:3, 3] - pos[0, i]).max(), np.abs(t[:3, :3] - rot[0, i]).max())
        tcp, _ = kin.tcp(q)
        worst = max(worst, np.abs(model.get_transform("tcp", "base_link")[:3, 3] - tcp[0]).max())
    assert worst <= 1e-9, worst


def test_each_capsule_is_a_cylinder_between_two_spheres_on_its_segment(model):
    for cap in PROFILE.capsules:
        link = model.link_map["base_link" if cap.frame == 0 else f"link{cap.frame}"]
        mine = {c.name: c for c in link.collisions if c.name.startswith(f"{cap.name}:")}
        assert set(mine) == {f"{cap.name}: cylinder", f"{cap.name}: sphere from", f"{cap.name}: sphere to"}
        cyl = mine[f"{cap.name}: cylinder"]
        assert cyl.geometry.cylinder.radius == cap.radius_m
        assert abs(cyl.geometry.cylinder.length - cap.length_m) < 1e-12
        # the cylinder's axis (its local z) runs from one capsule end to the other
        half = cyl.origin[:3, :3] @ [0.0, 0.0, 0.5 * cyl.geometry.cylinder.length]
        ends = sorted([tuple(np.round(cyl.origin[:3, 3] - half, 12)), tuple(np.round(cyl.origin[:3, 3] + half, 12))])
        assert np.allclose(ends, sorted([tuple(cap.from_m), tuple(cap.to_m)]), atol=1e-12)
        assert np.allclose(mine[f"{cap.name}: sphere from"].origin[:3, 3], cap.from_m, atol=1e-15)
        assert mine[f"{cap.name}: sphere to"].geometry.sphere.radius == cap.radius_m


def test_pickctl_robot_urdf_writes_the_file_and_refuses_a_profile_without_efforts(tmp_path):
    out = tmp_path / "mk2.urdf"
    r = subprocess.run([PICKCTL, "robot", "urdf", "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert yourdfpy.URDF.load(str(out), load_meshes=False).actuated_joint_names[-1] == "joint5"
    shipped = Path(__file__).parents[1] / "mk2spec/robot/mk2.toml"
    bare = tmp_path / "bare.toml"
    bare.write_text("\n".join(line for line in shipped.read_text().splitlines() if not line.startswith("effort_max")))
    r = subprocess.run([PICKCTL, "robot", "urdf", "--profile", str(bare)], capture_output=True, text=True)
    assert r.returncode == 2 and "limits.effort_max_nm is missing" in r.stderr, r.stderr
