from daemon.clock import SimulatedClock
from daemon.loop import RealTimeLoop


def test_absolute_deadlines_do_not_drift():
    clock = SimulatedClock(start_ns=0)
    seen = []

    def tick(now):
        seen.append(now)
        clock.advance(1_000_000)  # each tick takes 1 ms of a 4 ms period

    loop = RealTimeLoop(tick, 250.0, clock)
    loop.run(max_ticks=100)
    assert [b - a for a, b in zip(seen, seen[1:])] == [4_000_000] * 99
    st = loop.stats()
    assert st.overruns == 0 and st.missed_deadlines == 0 and st.lateness_max_us == 0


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
    assert tripped == [5, 6]
    assert st.consecutive_overruns == 0  # recovered
