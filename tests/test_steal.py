"""tests.support.steal: the hypervisor's steal read per CPU from /proc/stat, and weighed over a window."""

import time

from tests.support.steal import TICK_S, StealSampler, steal_s, steal_ticks


def test_steal_is_read_per_cpu_and_never_goes_back():
    first = steal_ticks()
    assert len(first) == sum(1 for line in open("/proc/stat") if line[:3] == "cpu" and line[3].isdigit())
    time.sleep(0.05)
    later = steal_ticks()
    assert len(later) == len(first) and all(b >= a for a, b in zip(first, later, strict=True))
    assert abs(steal_s() - sum(later) * TICK_S) < 1.0


def test_a_window_is_weighed_by_the_cpu_that_lost_most_between_its_enclosing_samples():
    s = StealSampler(period_s=0.005)
    s._t_ns = [0, 10_000_000, 20_000_000, 30_000_000]  # samples at 0, 10, 20, 30 ms
    s._ticks = [[0, 0], [1, 0], [1, 3], [2, 3]]
    stolen_s, window_s = s.in_window(12_000_000, 18_000_000)  # inside 10..20 ms: cpu1 lost 3 ticks
    assert stolen_s == 3 * TICK_S and abs(window_s - 0.010) < 1e-12
    stolen_s, window_s = s.in_window(5_000_000, 25_000_000)  # 0..30 ms: cpu1 3, cpu0 2: the most
    assert stolen_s == 3 * TICK_S and abs(window_s - 0.030) < 1e-12
    assert s.in_window(25_000_000, 40_000_000) == (0.0, 0.0)  # past the last sample: not known


def test_the_sampler_follows_the_counters_while_it_runs():
    with StealSampler(period_s=0.002) as s:
        time.sleep(0.05)
    assert len(s._t_ns) >= 5 and s._t_ns == sorted(s._t_ns)
    assert all(len(t) == len(s._ticks[0]) for t in s._ticks)
