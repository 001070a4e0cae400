import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from mk2spec.errors import InputError
from mk2spec.robot.profile import parse_profile


def _mk2():
    return tomllib.loads(resources.files("mk2spec.robot").joinpath("mk2.toml").read_text())


def test_table_2_is_read_as_link_side_degrees(profile):
    assert np.allclose(np.degrees(profile.velocity_max_rad_s), [150, 90, 140, 180, 476])
    assert np.allclose(np.degrees(profile.acceleration_max_rad_s2), [290, 285, 304, 476, 100])
    # The table's last column is acceleration / velocity in 1/s.
    ratio = profile.acceleration_max_rad_s2 / profile.velocity_max_rad_s
    assert np.allclose(ratio, [1.93, 3.16, 2.17, 2.64, 0.21], atol=0.01)


def test_table_1_limits_and_encoder_resolution(profile):
    assert np.allclose(np.degrees(profile.position_min_rad), [-152.5, -125, -117.5, -22.5, -180])
    assert np.allclose(np.degrees(profile.position_max_rad), [152.5, 30, 117.5, 202.5, 180])
    # 1000 counts x4 quadrature on the motor, times the gear ratio on the link.
    assert np.allclose(profile.counts_per_link_rev, [480000, 640000, 576000, 480000, 352000])
    assert profile.settle_time_s == 0.2


def test_capsule_ends_follow_the_dh_offsets(profile):
    caps = {c.name: c for c in profile.capsules}
    assert np.allclose(caps["upper arm"].to_m, [0.27, 0, 0])
    assert np.allclose(caps["gripper"].to_m, [0, 0, 0.12])
    assert np.allclose(caps["base column"].from_m, [0, 0, -0.30])
    assert [c.radius_m for c in profile.capsules] == [0.09, 0.07, 0.05, 0.045, 0.04, 0.035]


def test_unknown_key_is_named():
    data = _mk2()
    data["limits"]["velocity_max_rad_s"] = [1, 2, 3, 4, 5]
    with pytest.raises(InputError, match=r"limits: unknown key\(s\) velocity_max_rad_s"):
        parse_profile(data)


def test_wrong_count_is_named():
    data = _mk2()
    data["limits"]["acceleration_max_deg_s2"] = [290, 285]
    with pytest.raises(InputError, match=r"acceleration_max_deg_s2: expected 5 values \(one per joint\), got 2"):
        parse_profile(data)


def test_capsule_end_must_be_rigid_in_its_frame():
    data = _mk2()
    data["capsule"][2]["to"] = "origin 4"
    with pytest.raises(InputError, match=r"upper arm\)\.to: 'origin 4' is not rigid in frame 2"):
        parse_profile(data)


def test_limits_must_be_ordered():
    data = _mk2()
    data["limits"]["position_min_deg"][1] = 40.0
    with pytest.raises(InputError, match="joint 2 position_min_deg 40"):
        parse_profile(data)


def test_limit_violation_text(profile):
    q = profile.home_rad.copy()
    q[0] = math.radians(160)
    (msg,) = profile.limit_violations(q, "goal")
    assert msg == "goal joint 1 = 160.000 deg is outside [-152.5, 152.5] deg"
