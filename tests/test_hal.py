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


def test_every_look_ahead_row_is_checked_like_the_setpoint(hw, profile):
    """The rows a command hands on leave the daemon too: one outside a joint's range, one with a
    velocity above the profile's, one jumping from the row before: refused, named, nothing sent."""
    home = profile.home_rad
    hw.write(_cmd(home, t=1_000_000))

    def ahead(q_deg_offsets, v=None):
        rows = np.zeros((len(q_deg_offsets), 15))
        rows[:, :5] = home + np.radians(q_deg_offsets)
        if v is not None:
            rows[:, 5:10] = v
        return rows

    step = [[0.0, 0.0, 0.1 * j, 0.0, 0.0] for j in range(1, 5)]  # 0.1 deg per 4 ms = 25 deg/s
    good = JointCommand(home, np.zeros(5), np.zeros(5), 5_000_000, ahead(step), 4_000_000)
    hw.write(good)
    out = ahead(step)
    out[2, 1] = np.radians(31.0)  # joint 2 tops out at 30 deg
    with pytest.raises(LimitViolation, match=r"row 3 \(\+12 ms\): joint 2 position 31.000 deg is outside \[-125.0, 30"):
        hw.write(JointCommand(home, np.zeros(5), np.zeros(5), 9_000_000, out, 4_000_000))
    fast = np.zeros(5)
    fast[0] = np.radians(160.0)
    with pytest.raises(LimitViolation, match=r"row 1 \(\+4 ms\): joint 1 velocity 160.00 deg/s exceeds 150.0 deg/s"):
        hw.write(JointCommand(home, np.zeros(5), np.zeros(5), 9_000_000, ahead(step, fast), 4_000_000))
    jump = ahead(step)
    jump[3, 2] += np.radians(1.0)  # 1 deg in 4 ms = 250 deg/s > 140
    with pytest.raises(LimitViolation, match=r"row 4 \(\+16 ms\): joint 3 jumps 1.100 deg in 4.0 ms"):
        hw.write(JointCommand(home, np.zeros(5), np.zeros(5), 9_000_000, jump, 4_000_000))
    nan = ahead(step)
    nan[0, 4] = np.nan
    with pytest.raises(LimitViolation, match=r"row 1 \(\+4 ms\): joint 5 position nan"):
        hw.write(JointCommand(home, np.zeros(5), np.zeros(5), 9_000_000, nan, 4_000_000))


def test_error_path_leaves_the_arm_stopped_and_recover_needs_rest(hw, profile):
    hw.write(_cmd(profile.home_rad, t=1_000_000))
    hw.on_error("test")
    assert hw.lifecycle.value == "error"
    with pytest.raises(LifecycleError):
        hw.write(_cmd(profile.home_rad, t=2_000_000))
    st = hw.read(500_000_000)
    assert "HOST_ERROR" in st.faults and not st.moving
    assert hw.recover() and hw.lifecycle.value == "active"


def test_the_model_runs_the_look_ahead_it_was_handed(hw, profile):
    """Setpoints that stop coming after one with look-ahead: the simulated drive's reference runs
    through the rows it was handed, one every 4 ms (here: braking to rest), not on at the last
    setpoint's velocity as it would without them."""
    home = profile.home_rad
    hw.write(_cmd(home, t=1_000_000))
    v0 = np.radians(20.0)  # joint 1 at 20 deg/s, braking at 1000 deg/s^2: at rest after 20 ms
    a = -np.radians(1000.0)
    rows = np.zeros((8, 15))
    for j in range(8):
        tau = min(0.004 * (j + 1), 0.020)
        rows[j, 0] = home[0] + v0 * tau + 0.5 * a * tau * tau
        rows[j, 1:5] = home[1:]
        rows[j, 5] = v0 + a * tau
        rows[j, 10] = a if tau < 0.020 else 0.0
    v = np.zeros(5)
    v[0] = v0
    acc = np.zeros(5)
    acc[0] = a
    hw.write(JointCommand(home, v, acc, 5_000_000, rows, 4_000_000))
    m = hw.model
    t_sp = m.sp_t
    for j in range(1, 9):
        m.advance_to(t_sp + 0.004 * j)
        ref, vel, _ = m._reference()
        assert abs(m.t - (t_sp + 0.004 * j)) < 1e-9
        assert np.allclose(ref, rows[j - 1, :5], atol=1e-12) and np.allclose(vel, rows[j - 1, 5:10]), j
    rest_deg = np.degrees(rows[-1, 0] - home[0])
    assert abs(rest_deg - 0.2) < 1e-9  # v0^2 / 2|a|: where the rows bring it to rest
    hw.write(JointCommand(rows[-1, :5], np.zeros(5), np.zeros(5), 45_000_000))
    assert not m.buffered  # a setpoint without look-ahead clears the buffer


def test_link_events_reported_before_anyone_listens_are_told_when_someone_does():
    """A link's anomalies during activate() (before the real-time controller exists and listens)
    reach the log when it starts listening, in order, each kind at most once a second."""
    from hal.link_events import HELD_EVENTS, LinkEvents

    link = LinkEvents()
    link._init_link_events()
    link.counts["checksum_retries"] += 1
    link._report("checksum_retries", command="CHECKSUM ON")
    link._report("checksum_retries", command="again")  # within the second: not told twice
    link._report("link_lost", url="/dev/pty")
    heard = []
    link.on_event = lambda event, level="warning", **fields: heard.append((event, level, fields))
    assert heard == [
        ("link_checksum_retries", "warning", {"count": 1, "command": "CHECKSUM ON"}),
        ("link_lost", "warning", {"count": 0, "url": "/dev/pty"}),
    ]
    quiet = LinkEvents()
    quiet._init_link_events()
    for i in range(HELD_EVENTS + 5):
        quiet._report(f"kind_{i}")
    assert quiet.counts["events_not_held"] == 5


def test_a_sink_says_how_many_ticks_its_link_needs_to_fill_a_span():
    """The start's lead (daemon.rt.runs.StreamingRuns.lead_ticks) comes from here. The wait's own
    ticks need records too, and the drive runs one row a tick: the MK2 stream at 115200 baud
    carries one record of 4 ticks a tick, a gain of 3, so a 0.2 s span at 200 Hz (40 rows) takes 14
    ticks and one for the record at rest at its head; CAN at 1 Mbit/s four a tick per axis (16
    rows, a gain of 15): 50 rows at 250 Hz take 4 + 1. A link that carries any window in one write
    needs none; one that carries a row a tick never gets ahead (no wait helps); nothing to fill
    needs none."""
    from hal.parts import SetpointSink

    assert SetpointSink(span_s=1.0, rows_per_tick=4).fill_ticks(40) == 15
    assert SetpointSink(span_s=0.75, rows_per_tick=16).fill_ticks(50) == 5
    assert SetpointSink(span_s=0.2).fill_ticks(50) == 0
    assert SetpointSink(span_s=1.0, rows_per_tick=1).fill_ticks(40) == 0
    assert SetpointSink(span_s=1.0, rows_per_tick=4).fill_ticks(0) == 0
    # a drive without a start gate (CAN): the start waits its start span beyond the fill, at rest
    assert SetpointSink(span_s=0.75, rows_per_tick=16, start_ticks=50).fill_ticks(50) == 55
