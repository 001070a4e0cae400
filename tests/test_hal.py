import numpy as np
import pytest

from hal import JointCommand, LifecycleError, LimitViolation, open_hardware


@pytest.fixture
def hw(profile):
    h = open_hardware("sim", profile)
    h.configure()
    h.activate()
    yield h
    h.shutdown()


def _cmd(q, v=None, t=1_000_000):
    q = np.asarray(q, dtype=float)
    return JointCommand(q, np.zeros(5) if v is None else np.asarray(v, dtype=float), np.zeros(5), t)


def test_lifecycle_order_is_enforced(profile):
    h = open_hardware("sim", profile)
    with pytest.raises(LifecycleError, match="not allowed in state unconfigured"):
        h.write(_cmd(profile.home_rad))
    h.configure()
    with pytest.raises(LifecycleError, match="needs active"):
        h.write(_cmd(profile.home_rad))
    h.activate()
    h.write(_cmd(profile.home_rad))
    assert h.read(2_000_000).position_rad.shape == (5,)
    h.deactivate()
    with pytest.raises(LifecycleError):
        h.write(_cmd(profile.home_rad))


def test_backends_are_chosen_by_name(profile):
    with pytest.raises(ValueError, match="unknown backend 'can0'"):
        open_hardware("can0", profile)
    with pytest.raises(ValueError, match=r"hal.sim: unknown setting\(s\) rate"):
        open_hardware("sim", profile, {"rate": 5})


def test_out_of_range_setpoint_is_refused_not_clipped(hw, profile):
    hw.write(_cmd(profile.home_rad, t=1_000_000))
    bad = profile.home_rad.copy()
    bad[1] = np.radians(31.0)
    with pytest.raises(LimitViolation, match=r"setpoint joint 2 = 31.000 deg is outside \[-125.0, 30.0\] deg"):
        hw.write(_cmd(bad, t=2_000_000))
    assert np.allclose(hw.model.sp_pos, profile.home_rad)  # nothing was sent


def test_velocity_feed_forward_above_the_profile_is_refused(hw, profile):
    v = np.zeros(5)
    v[0] = np.radians(160.0)
    with pytest.raises(LimitViolation, match="joint 1 velocity 160.00 deg/s exceeds 150.0 deg/s"):
        hw.write(_cmd(profile.home_rad, v))


def test_a_jump_implying_excess_velocity_is_refused(hw, profile):
    hw.write(_cmd(profile.home_rad, t=1_000_000))
    jump = profile.home_rad + np.radians([0, 0, 1.0, 0, 0])  # 1 deg in 4 ms = 250 deg/s > 140
    with pytest.raises(LimitViolation, match=r"joint 3 jumps 1.000 deg in 4.0 ms \(250.0 deg/s, limit 140.0 deg/s\)"):
        hw.write(_cmd(jump, t=5_000_000))


def test_error_path_leaves_the_arm_stopped_and_recover_needs_rest(hw, profile):
    hw.write(_cmd(profile.home_rad, t=1_000_000))
    hw.on_error("test")
    assert hw.lifecycle.value == "error"
    with pytest.raises(LifecycleError):
        hw.write(_cmd(profile.home_rad, t=2_000_000))
    st = hw.read(500_000_000)
    assert "HOST_ERROR" in st.faults and not st.moving
    assert hw.recover() and hw.lifecycle.value == "active"
