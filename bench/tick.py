"""The tick's own cost, in process: RtController.tick and after_tick on the in-process simulated
MK2 (its physics step included), the arm held, 5 x 3000 ticks; microseconds per tick.

    python -m bench.tick

Run it in two checkouts one after the other (and again, interleaved) to compare the tick's code.
"""

import statistics
import time

from daemon.rt import messages as m
from daemon.rt.controller import RtController
from hal import open_hardware
from mk2spec.robot import default_profile


class Sink:
    """Takes the samples and events and keeps nothing."""

    dropped = 0

    def tick(self, b):
        pass

    def event(self, name, **f):
        pass


def main() -> None:
    p = default_profile()
    hal = open_hardware("sim", p, {})
    hal.configure()
    hal.activate()
    ctrl = RtController(p, hal, m.RtSettings(), Sink())
    t = time.monotonic_ns()
    period = 4_000_000
    res = []
    for _rep in range(5):
        t0 = time.perf_counter_ns()
        for k in range(3000):
            t += period
            ctrl.tick(t)
            ctrl.after_tick(t, t, t + 1000, k, 0, 0)
        res.append((time.perf_counter_ns() - t0) / 3000 / 1000)
    print("idle tick us per tick (5 reps):", [round(r, 1) for r in res], "median", round(statistics.median(res), 1))


if __name__ == "__main__":
    main()
