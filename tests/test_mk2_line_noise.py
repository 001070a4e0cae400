"""What a noisy line costs a streamed start (hal/mk2/line_noise.py): the factor on the line's time
per byte from the driver's own counters, and the larger prefix of points it asks for."""

import pytest

from hal.mk2.line_noise import MIN_LINES, LineNoise
from mk2spec.spline import stream_prefix


def test_a_clean_line_pays_nothing_and_too_few_lines_tell_nothing():
    noise = LineNoise(30.0)
    assert noise.factor(0.05, 0.2) == 1.0  # nothing noted
    noise.note(0.0, 0, 0, 0)
    noise.note(10.0, 400, 0, 0)
    assert noise.factor(0.05, 0.2) == 1.0  # 400 lines, none again
    few = LineNoise(30.0)
    few.note(0.0, 0, 0, 0)
    few.note(1.0, MIN_LINES - 1, 5, 1)
    assert few.factor(0.05, 0.2) == 1.0


def test_resends_cost_a_line_each_and_timeouts_the_reply_time():
    noise = LineNoise(30.0)
    noise.note(0.0, 1000, 50, 3)
    noise.note(20.0, 1200, 70, 5)  # 200 lines: 20 again, 2 waits of the reply time
    assert noise.factor(0.05, 0.2) == pytest.approx(1.0 + 20 / 200 + 2 * 0.2 / (200 * 0.05))


def test_the_memory_forgets_old_falters():
    noise = LineNoise(30.0)
    noise.note(0.0, 0, 0, 0)
    noise.note(5.0, 100, 40, 10)  # a burst of noise, then a clean line
    noise.note(40.0, 600, 40, 10)
    noise.note(70.0, 1100, 40, 10)
    assert noise.factor(0.05, 0.2) == 1.0  # the burst is more than 30 s old: the window is clean
    noise.note(75.0, 1200, 50, 10)
    assert noise.factor(0.05, 0.2) == pytest.approx(1.0 + 10 / 600)  # from t = 40 s on


def test_a_noisy_line_makes_the_streamed_start_hold_more_points_first():
    """The prefix before `MOVES ... STREAM` grows with the factor: more points are up before the
    arm starts, fewer go up while it runs."""
    lines, h_s, byte_s, lead_s = [40] * 30, 0.06, 10.0 * 1.27 / 9600, 0.2
    clean = stream_prefix(lines, h_s, byte_s, lead_s)
    noisy = stream_prefix(lines, h_s, byte_s * 1.4, lead_s)
    assert 3 <= clean < noisy <= len(lines)
