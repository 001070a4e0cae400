"""The simulated MK2 controller's protocol state machine, in-process (bytes and time in, bytes out):
program mode (vectors, queued motions, polls), the watchdogs, and the abort."""

import math

import numpy as np
import pytest

from daemon.core.timing import time_path
from firmware_sim.controller import Mk2Controller
from mk2spec import protocol as wire
from mk2spec.gripper import GRIPPER_STATES
from mk2spec.robot import default_profile
from mk2spec.spline import RATE_MARGIN, peak_rates


class Bench:
    """A controller driven at 1 kHz of its own time; lines in, parsed lines out."""

    def __init__(self, **kw):
        self.profile = default_profile()
        self.ctl = Mk2Controller(self.profile, **kw)
        self.t = 0.0
        self.splitter = wire.LineSplitter()
        self.cmd("NOECHO")
        self.cmd("HOME")

    def run(self, seconds: float, poll_every_s: float | None = None) -> None:
        last = self.t
        for _ in range(int(round(seconds * 1000))):
            self.t += 0.001
            self.ctl.tick(self.t)
            if poll_every_s is not None and self.t - last >= poll_every_s:
                self.poll()  # the host's heartbeat in program mode
                last = self.t

    def send(self, data: bytes) -> list:
        self.ctl.receive(data, self.t)
        return [wire.parse_controller_line(x) for x in self.splitter.feed(self.ctl.take_output(self.t))]

    def cmd(self, text: str) -> list:
        return [m for m in self.send(text.encode() + b"\r") if not isinstance(m, wire.Prompt)]

    def poll(self) -> wire.ProgramState:
        (st,) = self.send(b"Q\r")
        assert isinstance(st, wire.ProgramState)
        return st

    def upload(self, name: str, seg, n: int) -> int:
        """The segment sampled at n equally spaced instants, as the driver uploads it."""
        rpc = self.profile.rad_per_count
        t = np.linspace(0.0, seg.duration_s, n)
        s, _, _ = seg.sample_s(t)
        assert self.cmd(f"DIMP {name} {n}") == [wire.Done()]
        for i, q in enumerate(seg.start_rad + s[:, None] * seg.delta_rad):
            assert self.cmd(str(wire.setpv(name, i + 1, np.rint(q / rpc)).encode()[:-1], "ascii")) == [wire.Done()]
        return math.ceil(seg.duration_s * 1000)


@pytest.fixture
def bench():
    return Bench()


def _path(profile, *deg):
    wp = np.radians(
        np.array(
            [profile.home_deg if hasattr(profile, "home_deg") else np.degrees(profile.home_rad), *deg], dtype=float
        )
    )
    return time_path(wp, profile.velocity_max_rad_s, profile.acceleration_max_rad_s2, 0.2)


def test_a_programmed_motion_follows_its_profile_and_is_stamped(bench):
    p = bench.profile
    traj = _path(p, [40, -60, 70, 90, 0])
    seg = traj.segments[0]
    ms = bench.upload("A", seg, 16)
    band = np.ceil(math.radians(0.05) / p.rad_per_count).astype(int)
    assert bench.cmd("ARRIVAL " + " ".join(map(str, band))) == [wire.Done()]
    assert bench.cmd(f"MOVES A 1 16 {ms}") == [wire.Done()]
    t0 = bench.t
    worst = 0.0
    while bench.t - t0 < seg.duration_s:
        bench.run(0.02)
        st = bench.poll()
        assert st.motion == 0 and 0 <= st.started_ms - t0 * 1000 <= 1.01 and st.clock_ms == round(bench.t * 1000)
        q = np.array(st.counts) * p.rad_per_count
        s, _, _ = seg.sample_s(np.array([bench.t - t0]))
        worst = max(worst, float(np.max(np.abs(q - (seg.start_rad + s[0] * seg.delta_rad)))))
    assert worst < math.radians(2.0)  # a tracking lag well inside the following-error limit
    bench.run(0.5, poll_every_s=0.1)
    st = bench.poll()
    assert st.status & wire.ST_IN_POSITION and not st.status & wire.ST_MOVING
    arrived_s = (st.arrived_ms - st.started_ms) / 1000
    assert abs(arrived_s - seg.duration_s) < 0.03 * seg.duration_s  # the paper's measured-vs-computed
    assert np.max(np.abs(np.array(st.counts) - np.rint(seg.end_rad / p.rad_per_count))) <= 1


def test_queued_motions_run_one_after_the_other_with_a_settle_between(bench):
    p = bench.profile
    traj = _path(p, [40, -60, 70, 90, 0], [10, -40, 50, 60, 20])
    for k, seg in enumerate(traj.segments):
        ms = bench.upload(f"S{k}", seg, 12)
        assert bench.cmd(f"MOVES S{k} 1 12 {ms}") == [wire.Done()]
    bench.run(0.01)
    started_0_ms = bench.poll().started_ms
    bench.run(traj.segments[0].duration_s + 0.04, poll_every_s=0.1)
    assert bench.poll().motion == 0  # still settling at the via point
    bench.run(traj.segments[1].duration_s + 0.6, poll_every_s=0.1)
    st = bench.poll()
    assert st.motion == 1 and st.status & wire.ST_IN_POSITION
    settle_s = (st.started_ms - started_0_ms) / 1000 - traj.segments[0].duration_s
    assert 0.1 < settle_s < 0.35  # the controller waited until in position (~0.2 s, the paper's)
    assert np.max(np.abs(np.array(st.counts) - np.rint(traj.segments[1].end_rad / p.rad_per_count))) <= 1


def test_a_motion_that_does_not_start_where_the_arm_is_is_refused(bench):
    p = bench.profile
    far = _path(p, [40, -60, 70, 90, 0], [10, -40, 50, 60, 20]).segments[1]  # starts at the via point
    ms = bench.upload("B", far, 10)
    (err,) = bench.cmd(f"MOVES B 1 10 {ms}")
    assert isinstance(err, wire.ErrorLine) and err.text.startswith("NOT AT START: axis 1 is ")
    assert "counts from B[1] (10 allowed)" in err.text


def test_too_fast_points_and_bad_commands_are_refused_with_the_reason(bench):
    p = bench.profile
    seg = _path(p, [40, -60, 70, 90, 0]).segments[0]
    ms = bench.upload("A", seg, 16)
    (err,) = bench.cmd(f"MOVES A 1 16 {ms // 2}")  # half the minimum time: 2x the velocity
    assert isinstance(err, wire.ErrorLine) and err.text.startswith("TOO FAST: axis ")
    (err,) = bench.cmd("MOVES A 1 3")
    assert err == wire.ErrorLine("SYNTAX: MOVES name first last duration_ms [STREAM] [ID kk]")
    (err,) = bench.cmd("MOVES Z 1 3 100")
    assert err == wire.ErrorLine("UNDEFINED VECTOR Z")
    (err,) = bench.cmd("SETPV A[17] 0 0 0 0 0")
    assert err == wire.ErrorLine("INDEX 17 OUT OF RANGE 1..16 OF A")
    (err,) = bench.cmd("SETPV A[1] 400000 0 0 0 0")
    assert isinstance(err, wire.ErrorLine) and err.code == wire.FAULT_CODES["AXIS LIMIT"]
    assert "A[1] joint 1 = 300.0" in err.text and "is outside [" in err.text
    assert bench.cmd("DIMP C 3") == [wire.Done()]
    (err,) = bench.cmd("MOVES C 1 3 500")
    assert err == wire.ErrorLine("POINT C[1] NOT SET")


def test_abort_stops_on_the_line_without_latching_a_fault(bench):
    p = bench.profile
    seg = _path(p, [40, -60, 70, 90, 0]).segments[0]
    ms = bench.upload("A", seg, 16)
    bench.cmd(f"MOVES A 1 16 {ms}")
    bench.run(0.45 * seg.duration_s)  # near the peak velocity
    assert bench.cmd("A") == [wire.Done()]
    bench.run(0.6)
    st = bench.poll()
    assert not st.status & (wire.ST_MOVING | wire.ST_FAULT) and st.fault == 0
    q = np.array(st.counts) * p.rad_per_count
    s = float(np.dot(q - seg.start_rad, seg.delta_rad) / np.dot(seg.delta_rad, seg.delta_rad))
    assert 0.3 < s < 0.99  # stopped part way ...
    off_line = q - (seg.start_rad + s * seg.delta_rad)
    assert np.max(np.abs(off_line)) < math.radians(0.1)  # ... on the straight line the planner proved free


def test_host_silence_stops_a_programmed_motion_and_latches_the_watchdog():
    bench = Bench(host_timeout_s=0.3)
    seg = _path(bench.profile, [40, -60, 70, 90, 0]).segments[0]
    ms = bench.upload("A", seg, 16)
    bench.cmd(f"MOVES A 1 16 {ms}")
    bench.run(seg.duration_s + 1.0)  # no poll, no command: the host is gone
    st = bench.poll()
    assert st.status & wire.ST_FAULT and st.fault_name == "WATCHDOG" and not st.status & wire.ST_MOVING
    assert st.arrived_ms == wire.NO_TIME  # it never got to the end
    (err,) = bench.cmd(f"MOVES A 1 16 {ms}")
    assert err.text == "WATCHDOG: FAULT LATCHED, RESET FIRST"


@pytest.mark.parametrize("silent_s, stopped", [(0.55, False), (0.7, True)])
def test_the_host_sets_the_host_watchdogs_patience(silent_s, stopped):
    """`HOSTWD 600`: a host silent 0.55 s mid-motion (a stalled host, longer than the 0.5 s it
    had) leaves the motion running to its end; 0.7 s stops it. Out of bounds, or no number:
    refused, the patience kept."""
    bench = Bench()
    assert bench.ctl.host_timeout_s == wire.HOST_WATCHDOG_S == 0.5  # a terminal's, until told
    for bad in ("HOSTWD 99", "HOSTWD 5001", "HOSTWD", "HOSTWD 1s"):
        (err,) = bench.cmd(bad)
        assert err.text == "SYNTAX: HOSTWD ms (100 to 5000)", bad
    assert bench.cmd("HOSTWD 600") == [wire.Done()] and bench.ctl.host_timeout_s == 0.6
    seg = _path(bench.profile, [40, -60, 70, 90, 0]).segments[0]
    ms = bench.upload("A", seg, 16)
    bench.cmd(f"MOVES A 1 16 {ms}")
    bench.run(0.1, poll_every_s=0.05)
    bench.poll()
    bench.run(silent_s)  # the host stands still (the motion takes 0.74 s: it trips within it)
    bench.poll()
    bench.run(seg.duration_s, poll_every_s=0.1)
    st = bench.poll()
    assert bool(st.status & wire.ST_FAULT) is stopped and (st.fault_name == "WATCHDOG") is stopped
    assert (st.arrived_ms == wire.NO_TIME) is stopped


def test_stream_silence_stops_the_arm_and_latches_the_watchdog(bench):
    p = bench.profile
    assert bench.cmd("STREAM 200") == [wire.Done()]
    rpc = p.rad_per_count
    q = p.home_rad.copy()
    for k in range(40):  # accelerate joint 1 at 2 rad/s^2 for 0.2 s
        q[0] = p.home_rad[0] + 0.5 * 2.0 * (0.005 * k) ** 2
        (st,) = bench.send(wire.SetpointFrame(k, tuple(int(c) for c in np.rint(q / rpc))).encode())
        assert isinstance(st, wire.StateFrame) and st.seq == k
        bench.run(0.005)
    bench.run(0.6)  # the host goes silent mid-move
    (st,) = bench.send(wire.SetpointFrame(40, tuple(int(c) for c in np.rint(q / rpc))).encode())
    assert st.status & wire.ST_PROTECTIVE_STOP and st.fault_name == "WATCHDOG"
    assert not st.status & wire.ST_MOVING


def test_with_checksums_required_a_corrupted_or_unchecked_line_is_refused_not_executed(bench):
    assert bench.send(wire.with_checksum("CHECKSUM ON")) == [wire.Done(), wire.Prompt()]
    assert bench.cmd("DIMP A 3") == [wire.ErrorLine("CHECKSUM REQUIRED")]
    assert bench.send(wire.with_checksum("DIMP A 3")) == [wire.Done(), wire.Prompt()]
    good = wire.setpv("A", 1, (0, -160000, 144000, 120000, 0)).encode()
    bad = good.replace(b"144000", b"144001")  # a digit changed on the line, the checksum not
    before = bench.ctl.counters.bad_frames
    assert bench.send(bad) == [wire.ErrorLine("BAD CHECKSUM"), wire.Prompt()]
    assert bench.ctl.counters.bad_frames == before + 1
    assert np.isnan(bench.ctl.vectors["A"][0]).all()  # never applied
    assert bench.send(good) == [wire.Done(), wire.Prompt()]
    assert bench.ctl.vectors["A"][0][2] == 144000
    assert bench.send(b"Q\r") == [wire.ErrorLine("CHECKSUM REQUIRED"), wire.Prompt()]  # even a poll


def _stream_run(ticks, seq_of):
    """Joint 1 accelerating at 2 rad/s^2 to 1.5 rad/s, then cruising; a frame at each of `ticks`
    (5 ms each); the arm's joint 1 (rad) after each frame, by tick."""
    b = Bench()
    p, rpc = b.profile, b.profile.rad_per_count
    assert b.cmd("STREAM 200") == [wire.Done()]
    out = {}
    for n, k in enumerate(ticks):
        while b.t < 0.005 * k - 1e-9:
            b.run(0.001)
        q = p.home_rad.copy()
        t, t_acc = 0.005 * k, 0.75
        q[0] += 0.5 * 2.0 * min(t, t_acc) ** 2 + 1.5 * max(0.0, t - t_acc)
        (st,) = b.send(wire.SetpointFrame(seq_of(n, k) & 0xFF, tuple(int(c) for c in np.rint(q / rpc))).encode())
        assert isinstance(st, wire.StateFrame) and not st.status & wire.ST_FAULT
        out[k] = st.counts[0] * rpc[0]
    return out, b.ctl.counters.sequence_gaps


def test_ticks_the_host_skipped_do_not_jolt_the_stream():
    """A host that overran skips ticks (here 170..173, a 20 ms stall at 1.5 rad/s). Its sequence numbers count
    ticks, so the controller knows those samples are further apart: the arm stays with the motion.
    Numbered by frame instead, the gap would read as a jump and jolt the arm."""
    every = list(range(200))
    skipping = [*range(0, 170), *range(174, 200)]
    smooth, _ = _stream_run(every, lambda n, k: k)
    by_tick, gaps = _stream_run(skipping, lambda n, k: k)
    by_frame, _ = _stream_run(skipping, lambda n, k: n)
    after = range(174, 200)
    tick_dev = max(abs(by_tick[k] - smooth[k]) for k in after)
    frame_dev = max(abs(by_frame[k] - smooth[k]) for k in after)
    assert gaps == 1
    assert tick_dev < math.radians(0.01), math.degrees(tick_dev)
    assert frame_dev > math.radians(0.03), math.degrees(frame_dev)


def test_the_gripper_in_program_mode_reports_its_state_and_when_it_entered_it(bench):
    assert bench.cmd("CLOSE") == [wire.Done()]
    t_cmd_ms = round(bench.t * 1000)
    st = bench.poll()
    assert st.gripper == 1 and st.gripper_ms == t_cmd_ms  # closing, since the command
    bench.run(0.3)
    st = bench.poll()
    assert st.gripper == 2 and st.gripper_ms == t_cmd_ms + 250  # holding, 0.25 s later
    bench.ctl.model.gripper.miss_next(True)
    bench.cmd("OPEN")
    bench.run(0.2)
    assert bench.poll().gripper == 0
    bench.cmd("CLOSE")
    bench.run(0.3)
    assert bench.poll().gripper == 3  # closed on nothing
    assert bench.cmd("STAT")[0].text.startswith("STAT")  # and the line is still the line


def test_the_gripper_in_stream_mode_takes_g_frames_and_reports_in_r_frames(bench):
    assert bench.cmd("STREAM 200") == [wire.Done()]
    counts = tuple(int(c) for c in bench.ctl.model.counts)

    def step(seq):
        bench.run(0.005)
        (r,) = bench.send(wire.SetpointFrame(seq, counts).encode())
        return r

    assert step(0).gripper == 0
    assert bench.send(wire.GripperFrame(True).encode()) == []  # no reply of its own
    states = [step(k).gripper for k in range(1, 60)]
    assert states[0] == 1 and states[-1] == 2 and states.index(2) in range(48, 53)  # 0.25 s at 5 ms a frame
    assert bench.ctl.counters.bad_frames == 0


def _queue_pick(bench, miss: bool):
    """approach (segment 0), QGRIP CLOSE, retreat (segment 1), QGRIP OPEN: queued at once."""
    p = bench.profile
    traj = _path(p, [40, -60, 70, 90, 0], [10, -40, 50, 60, 20])
    bench.ctl.model.gripper.miss_next(miss)
    for k, seg in enumerate(traj.segments):
        ms = bench.upload(f"S{k}", seg, 12)
        assert bench.cmd(f"MOVES S{k} 1 12 {ms}") == [wire.Done()]
        assert bench.cmd("QGRIP CLOSE" if k == 0 else "QGRIP OPEN") == [wire.Done()]
    return traj


def test_queued_gripper_actions_run_between_the_motions_without_the_host(bench):
    traj = _queue_pick(bench, miss=False)
    polls = []
    bench.run(0.001)
    t0 = bench.t
    while bench.t - t0 < traj.motion_time_s + 2.0:
        bench.run(0.05)
        polls.append(bench.poll())
    st = polls[-1]
    assert st.motion == 3 and GRIPPER_STATES[st.gripper] == "open" and st.status & wire.ST_IN_POSITION
    stamps = {}
    for k in range(4):
        (line,) = bench.cmd(f"MSTAT {k}")
        report = wire.parse_mstat(line.text)
        (started, arrived, finished), kk = report.stamps, report.item
        assert (
            kk == k
            and report.state is None
            and report.final
            and wire.NO_TIME not in (started, arrived, finished)
            and started <= arrived <= finished
        )
        stamps[k] = (started / 1000, arrived / 1000, finished / 1000)
    # The close starts when the approach is in position, takes the gripper's 0.25 s, and the
    # retreat starts the same millisecond it is done; the open after the retreat takes 0.15 s.
    assert stamps[1][0] == stamps[0][2] >= stamps[0][1]  # the close starts when the approach is in position
    assert stamps[1][1] - stamps[1][0] == pytest.approx(0.25, abs=0.0015)
    assert stamps[2][0] - stamps[1][1] == pytest.approx(0.0, abs=0.0015)
    assert stamps[3][1] - stamps[3][0] == pytest.approx(0.15, abs=0.0015)
    assert np.max(np.abs(np.array(st.counts) - np.rint(traj.segments[1].end_rad / bench.profile.rad_per_count))) <= 1


def test_a_queued_close_that_ends_empty_halts_the_queue_where_the_arm_is(bench):
    traj = _queue_pick(bench, miss=True)
    bench.run(traj.motion_time_s + 2.0, poll_every_s=0.1)
    st = bench.poll()
    assert st.motion == 1 and GRIPPER_STATES[st.gripper] == "empty"  # the retreat never started
    end0 = np.rint(traj.segments[0].end_rad / bench.profile.rad_per_count)
    assert np.max(np.abs(np.array(st.counts) - end0)) <= 1 and not st.status & wire.ST_MOVING
    (line,) = bench.cmd("MSTAT 2")
    assert wire.parse_mstat(line.text).stamps == (wire.NO_TIME,) * 3  # dropped, never started
    # What the host queued meanwhile, a poll late, does not run either: refused until CLRBUF.
    assert bench.cmd(f"MOVES S1 1 12 {math.ceil(traj.segments[1].duration_s * 1000)}") == [
        wire.ErrorLine("QUEUE HALTED: CLRBUF FIRST")
    ]
    assert bench.cmd("QGRIP OPEN") == [wire.ErrorLine("QUEUE HALTED: CLRBUF FIRST")]
    assert bench.cmd("CLRBUF") == [wire.Done()] and bench.cmd("QGRIP OPEN") == [wire.Done()]
    assert bench.cmd("QGRIP SHUT") == [wire.ErrorLine("SYNTAX: QGRIP CLOSE or QGRIP OPEN [ID kk]")]
    (line,) = bench.cmd("MSTAT 9")  # never queued since CLRBUF: as good as dropped
    assert wire.parse_mstat(line.text) == wire.ItemReport(9, None, wire.NO_TIME, wire.NO_TIME, wire.NO_TIME)


def test_the_drivers_sparse_points_stay_within_tolerance_and_pass_the_controllers_checks(bench):
    """mk2spec.spline.segment_points: the fewest points whose spline (the controller's, computed
    by the driver as the controller will) stays within 0.05 deg of the plan; MOVES takes them."""
    from mk2spec.spline import segment_points, spline_error_rad

    p = bench.profile
    rpc = p.rad_per_count
    rng = np.random.default_rng(7)
    dense_total = sparse_total = 0
    lo, hi = np.degrees(p.position_min_rad) + 5, np.degrees(p.position_max_rad) - 5
    for k in range(12):
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        seg = _path(p, a.tolist(), (a + np.clip(b - a, -40, 40)).tolist()).segments[1]
        dense = segment_points(seg, rpc, 0.04)
        sparse = segment_points(
            seg,
            rpc,
            0.04,
            tolerance_rad=math.radians(0.05),
            max_interval_s=0.12,
            velocity_max=p.velocity_max_rad_s,
            acceleration_max=p.acceleration_max_rad_s2,
        )
        assert np.degrees(spline_error_rad(seg, sparse, rpc)).max() <= 0.05
        dense_total, sparse_total = dense_total + len(dense), sparse_total + len(sparse)
        # The controller takes them: the first point where the arm is, within its rate bounds.
        bench.ctl.queue.hold_rad = None
        bench.ctl.model.theta = sparse[0] * rpc
        bench.ctl.model.counts = sparse[0].astype(np.int64)
        assert bench.cmd(f"DIMP V{k} {len(sparse)}") == [wire.Done()]
        for i, c in enumerate(sparse):
            assert bench.cmd(_strip(wire.setpv(f"V{k}", i + 1, c))) == [wire.Done()]
        assert bench.cmd(f"MOVES V{k} 1 {len(sparse)} {math.ceil(seg.duration_s * 1000)}") == [wire.Done()]
        assert bench.cmd("CLRBUF") == [wire.Done()]
    assert sparse_total <= 0.7 * dense_total  # the line's bytes per second of motion


def test_the_drivers_point_count_is_the_fewest_that_passes_though_the_error_is_not_monotone_in_it():
    """The spline's error is not monotone in the point count (a rest-to-rest triangle is followed
    closer with its switch instant between two points than at one): the count segment_points
    returns is the fewest from the sparsest up that passes, as trying every count says, and for a
    short triangle that is fewer than a bisection over the count lands on."""
    from mk2spec.spline import points_at, segment_points, spline_error_rad

    p = default_profile()
    rpc = p.rad_per_count
    tol = np.full(p.dof, math.radians(0.05))
    kw = dict(
        tolerance_rad=tol,
        max_interval_s=0.12,
        velocity_max=p.velocity_max_rad_s,
        acceleration_max=p.acceleration_max_rad_s2,
    )

    def passes(seg, n: int) -> bool:
        pts = points_at(seg, rpc, n)  # the profile at n equally spaced instants, in counts
        vel, acc = peak_rates(pts * rpc, seg.duration_s / (n - 1))
        return bool(
            np.all(spline_error_rad(seg, pts, rpc) <= tol)
            and np.all(vel <= RATE_MARGIN * p.velocity_max_rad_s)
            and np.all(acc <= RATE_MARGIN * p.acceleration_max_rad_s2)
        )

    fewer_than_bisection = 0
    rng = np.random.default_rng(3)
    moves = [[8, -6, 5, 4, 0]] + [rng.uniform(-40, 40, p.dof).tolist() for _ in range(8)]
    for move in moves:
        seg = _path(p, (np.degrees(p.home_rad) + move).tolist()).segments[0]
        got = len(segment_points(seg, rpc, 0.04, **kw))
        sparsest = max(5, math.ceil(seg.duration_s / 0.12) + 1)
        assert passes(seg, got), move
        assert not any(passes(seg, n) for n in range(sparsest, got)), (move, got)
        lo, hi = sparsest, max(5, math.ceil(seg.duration_s / 0.04) + 1)
        while lo < hi:  # what a bisection alone lands on
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if passes(seg, mid) else (mid + 1, hi)
        fewer_than_bisection += got < lo
    assert fewer_than_bisection >= 1  # the short triangle: 6 points where the bisection takes 8


def _strip(cmd) -> str:
    return cmd.encode(checksummed=False)[:-1].decode("ascii")
