from itertools import pairwise

from daemon.rt.clock import SimulatedClock
from daemon.rt.loop import RealTimeLoop


def test_absolute_deadlines_do_not_drift():
    clock = SimulatedClock(start_ns=0)
    seen = []

    def tick(now):
        seen.append(now)
        clock.advance(1_000_000)  # each tick takes 1 ms of a 4 ms period

    loop = RealTimeLoop(tick, 250.0, clock)
    loop.run(max_ticks=100)
    assert [b - a for a, b in pairwise(seen)] == [4_000_000] * 99
    st = loop.stats()
    assert st.overruns == 0 and st.missed_deadlines == 0 and st.lateness_max_us == 0


def test_ticks_get_their_deadline_not_their_late_wake_up():
    clock = SimulatedClock(start_ns=0)
    seen = []
    late = iter([0, 700_000, 0, 1_500_000, 300_000] * 4)

    class LateClock:  # wakes up late by a varying amount, as a loaded kernel does
        def now_ns(self):
            return clock.now_ns()

        def sleep_until(self, t_ns):
            clock.sleep_until(t_ns)
            clock.advance(next(late))

    def tick(now):
        seen.append(now)

    loop = RealTimeLoop(tick, 250.0, LateClock())
    loop.run(max_ticks=20)
    assert [b - a for a, b in pairwise(seen)] == [4_000_000] * 19  # the sample grid is exact
    assert loop.stats().lateness_max_us == 1500.0  # and the lateness is still measured


def test_overruns_skip_deadlines_and_trip_the_limit():
    clock = SimulatedClock(start_ns=0)
    tripped = []
    durations = iter([1_000_000] * 5 + [9_000_000] * 6 + [1_000_000] * 5)

    def tick(now):
        clock.advance(next(durations))

    loop = RealTimeLoop(tick, 250.0, clock, max_consecutive_overruns=5, on_overrun_limit=tripped.append)
    loop.run(max_ticks=16)
    st = loop.stats()
    assert st.overruns == 6
    assert st.missed_deadlines == 12  # a 9 ms tick covers the next two 4 ms deadlines
    assert tripped == [5]  # once per run of overruns (a warning; lateness alone is no fault)
    assert st.consecutive_overruns == 0  # recovered
