"""An in-process pickd: supervisor, the real-time controller (run inline by a loop thread) and the
simulated MK2 on a simulated clock, so execution tests run faster than real time. The planner is
the real one, run inline. pickd itself runs the same controller in its own process (daemon.rt)."""

from __future__ import annotations

import time
from pathlib import Path

from daemon.core.scene import default_scene
from daemon.rt.clock import SimulatedClock
from daemon.rt.link import InlineRt
from daemon.rt.loop import RealTimeLoop
from daemon.runtime.planworker import InlinePlanningWorker
from daemon.runtime.supervisor import MotionSettings, Supervisor
from hal import open_hardware
from mk2spec.robot import default_profile


class SimRig:
    def __init__(
        self,
        record_dir: Path | None,
        rate_hz: float = 250.0,
        sim: dict | None = None,
        scene=None,
        speedup: float | None = None,
    ):
        self.profile = default_profile()
        self.scene = scene or default_scene()
        self.hal = open_hardware("sim", self.profile, sim or {})
        self.hal.configure()
        self.hal.activate()
        self.clock = SimulatedClock(speedup=speedup)
        self.sup = Supervisor(
            self.profile,
            self.scene,
            InlinePlanningWorker(None, 0.01, 2.0),
            MotionSettings(record_dir=record_dir, rate_hz=rate_hz),
        )
        self.rt = InlineRt(
            self.profile, self.hal, self.sup.settings.realtime(), self.sup.on_rt_tick, self.sup.on_rt_event
        )
        self.sup.rt = self.rt
        self.sup.now_ns = self.clock.now_ns
        self.loop = RealTimeLoop(self.rt.controller.tick, rate_hz, self.clock, 5)
        self.rt.attach(self.loop)
        self.loop.start()
        self.wait(lambda: self.sup.hold_rad is not None)

    @property
    def controller(self):
        return self.rt.controller

    @property
    def sim_time_s(self) -> float:
        return self.clock.now_ns() * 1e-9

    def wait(self, predicate, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out waiting; supervisor state {self.sup.state}, fault {self.sup.fault_reason}"
                )
            time.sleep(0.001)

    def wait_result(self, after=None):
        """Until a run's result other than `after` is published, and that result. The supervisor
        publishes it last when a run ends (daemon/runtime/follow.py), after clearing the run and
        setting the state it left: a wait for `sup.run is None` alone can wake between the two
        and read no result yet (seen once in CI: `last_result` None)."""
        self.wait(lambda: self.sup.last_result is not None and self.sup.last_result is not after)
        return self.sup.last_result

    def wait_sim(self, seconds: float) -> None:
        end = self.sim_time_s + seconds
        self.wait(lambda: self.sim_time_s >= end)

    def close(self) -> None:
        self.loop.stop()
        self.hal.shutdown()
