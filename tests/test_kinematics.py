import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mk2spec.errors import UnreachableError
from mk2spec.robot.kinematics import Kinematics, PickerIk


@pytest.fixture(scope="module")
def kin(profile):
    return Kinematics(profile)


def test_all_zeros_puts_the_frames_on_the_x_axis(kin):
    origins = kin.origins(np.zeros(5))[0]
    assert np.allclose(origins[1:, 0], [0, 0.20, 0.47, 0.70, 0.85])
    assert np.allclose(origins[:, 1:], 0)
    tcp, approach = kin.tcp(np.zeros(5))
    assert np.allclose(tcp[0], [0.85, 0, 0.12])  # gripper along z5 = z0, pointing up
    assert np.allclose(approach[0], [0, 0, 1])


def test_hand_computed_pose(kin):
    # Base turned 90 deg, upper arm straight up (theta2 = -90), forearm forward (theta3 = +90).
    q = np.radians([90, -90, 90, 0, 0])
    o = kin.origins(q)[0]
    assert np.allclose(o[2], [0, 0.20, 0])
    assert np.allclose(o[3], [0, 0.20, 0.27])
    assert np.allclose(o[4], [0, 0.43, 0.27])
    assert np.allclose(o[5], [0, 0.58, 0.27])
    tcp, _ = kin.tcp(q)
    assert np.allclose(tcp[0], [0, 0.58, 0.39])


def test_home_holds_the_gripper_horizontal_forward(kin, profile):
    tcp, approach = kin.tcp(profile.home_rad)
    assert np.allclose(tcp[0], [0.55, 0, 0.12])
    assert np.allclose(approach[0], [1, 0, 0])


def test_vectorised_matches_one_at_a_time(kin, profile):
    rng = np.random.default_rng(3)
    qs = rng.uniform(profile.position_min_rad, profile.position_max_rad, (50, 5))
    batch = kin.origins(qs)
    for i in (0, 17, 49):
        assert np.allclose(batch[i], kin.origins(qs[i])[0])


def _q(profile):
    lo, hi = profile.position_min_rad, profile.position_max_rad
    return st.tuples(*[st.floats(float(lo[i]), float(hi[i])) for i in range(5)]).map(np.array)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_ik_recovers_every_configuration(profile, kin, data):
    q = data.draw(_q(profile))
    tcp, approach = kin.tcp(q)
    sols = PickerIk(kin).solve(tcp[0], approach[0], roll_rad=q[4])
    assert any(np.allclose(s.q_rad, q, atol=1e-6) for s in sols)
    for s in sols:  # every solution reaches the same pose and respects the limits
        t, a = kin.tcp(s.q_rad)
        assert np.allclose(t[0], tcp[0], atol=1e-9) and np.allclose(a[0], approach[0], atol=1e-9)
        assert profile.within_limits(s.q_rad)


def test_default_approach_is_horizontal_away_from_the_base(kin):
    sols = PickerIk(kin).solve([0.4, 0.3, 0.1])
    assert sols
    for s in sols:
        _, a = kin.tcp(s.q_rad)
        assert np.allclose(a[0], [0.8, 0.6, 0.0])


def test_unreachable_target_says_why(kin):
    with pytest.raises(UnreachableError, match=r"unreachable: front arm: wrist pitch axis 1\.\d+ m from the shoulder"):
        PickerIk(kin).solve([1.5, 0.0, 0.0])


def test_approach_out_of_the_arm_plane_is_refused(kin):
    # The wrist sits 0.12 m behind the TCP along -y, so the arm plane turns to atan2(-0.12, 0.5)
    # and the sideways approach leaves it by asin(cos(13.50 deg)) = 76.50 deg.
    with pytest.raises(UnreachableError, match="leaves the arm plane by 76.50 deg"):
        PickerIk(kin).solve([0.5, 0.0, 0.1], approach=[0.0, 1.0, 0.0])
