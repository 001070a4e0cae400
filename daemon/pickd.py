"""pickd: the real-time daemon.

    pickd [--config FILE] [--socket PATH] [--record-dir DIR] [--check-config]

Opens the HAL named in the configuration (default: the simulated MK2), starts the planning
worker, the real-time loop and the control socket, and serves until SIGTERM or SIGINT; then it
brings a moving arm to rest along its path, closes the HAL and the records, and exits 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

from daemon.clock import MonotonicClock
from daemon.config import load_config
from daemon.errors import PickdError
from daemon.logs import configure_logging
from daemon.loop import RealTimeLoop
from daemon.planworker import PlanningWorker
from daemon.robot import default_profile, load_profile
from daemon.scene import default_scene, load_scene
from daemon.server import ControlApi, ControlServer
from daemon.supervisor import MotionSettings, State, Supervisor
from hal import HardwareError, open_hardware


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pickd", description="pickd: plans and executes MK2 picks")
    ap.add_argument("--config", help="configuration TOML (default /etc/pickd/pickd.toml if present)")
    ap.add_argument("--socket", help="control socket path (overrides the configuration)")
    ap.add_argument("--record-dir", help="directory for the MCAP records (overrides the configuration)")
    ap.add_argument("--check-config", action="store_true", help="validate the configuration and exit")
    return ap


class Daemon:
    def __init__(self, cfg, log):
        self.cfg, self.log = cfg, log
        self.profile = load_profile(cfg.profile_path) if cfg.profile_path else default_profile()
        self.scene = load_scene(cfg.scene_path) if cfg.scene_path else default_scene()
        self.hal = open_hardware(cfg.hal_backend, self.profile, cfg.hal_settings)
        self.worker = PlanningWorker(cfg.profile_path, cfg.margin_m, cfg.budget_s)
        self.supervisor = Supervisor(self.profile, self.scene, self.hal, self.worker,
                                     MotionSettings(cfg.arrival_tolerance_deg, cfg.settle_timeout_s,
                                                    cfg.start_tolerance_deg, cfg.record_dir), log)
        self.loop = RealTimeLoop(self.supervisor.tick, cfg.rate_hz, MonotonicClock(), cfg.max_consecutive_overruns,
                                 on_overrun_limit=lambda n: self.supervisor.fault(f"loop: {n} consecutive overruns"),
                                 realtime_priority=cfg.realtime_priority)
        self.supervisor.loop = self.loop
        self.server: ControlServer | None = None
        self.stop_event = threading.Event()

    def start(self) -> None:
        self.hal.configure()
        self.hal.activate()
        self.log.info("hal_active", backend=self.cfg.hal_backend)
        self.worker.warm_up()
        self.loop.start()
        self.server = ControlServer(self.cfg.socket_path, ControlApi(self.supervisor, self.log))
        self.server.serve_in_thread()
        self.log.info("ready", socket=str(self.cfg.socket_path), records=str(self.cfg.record_dir),
                      scene=self.scene.name, rate_hz=self.cfg.rate_hz, scheduling=self.loop.scheduling)

    def shutdown(self) -> None:
        sup = self.supervisor
        if sup.state in (State.MOVING, State.STOPPING) or sup.run is not None:
            self.log.info("shutdown_stopping_arm")
            sup.stop()
            deadline = time.monotonic() + 10.0
            while sup.run is not None and time.monotonic() < deadline:
                time.sleep(0.01)
        if self.server is not None:
            self.server.close()
        self.loop.stop()
        try:
            self.hal.shutdown()
        except HardwareError as exc:
            self.log.error("hal_shutdown_failed", error=str(exc))
        self.worker.shutdown()
        self.log.info("stopped")


def check_config(cfg) -> None:
    """Everything the daemon would load, loaded: the profile, the scene, the backend's settings."""
    profile = load_profile(cfg.profile_path) if cfg.profile_path else default_profile()
    scene = load_scene(cfg.scene_path) if cfg.scene_path else default_scene()
    from daemon.collision import CollisionWorld

    CollisionWorld(profile, scene, cfg.margin_m)
    open_hardware(cfg.hal_backend, profile, cfg.hal_settings)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    log = configure_logging()
    try:
        cfg = load_config(args.config)
        overrides = {}
        if args.socket:
            overrides["socket_path"] = Path(args.socket)
        if args.record_dir:
            overrides["record_dir"] = Path(args.record_dir)
        if overrides:
            from dataclasses import replace
            cfg = replace(cfg, **overrides)
        if args.check_config:
            check_config(cfg)
            print(f"pickd: configuration {cfg.source} is valid")
            return 0
        daemon = Daemon(cfg, log)
    except (PickdError, ValueError) as exc:
        print(f"pickd: error: {exc}", file=sys.stderr)
        return 2
    sys.setswitchinterval(0.0005)  # let the loop thread take the GIL back quickly
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        daemon.start()
    except (PickdError, HardwareError, OSError) as exc:
        log.error("start_failed", error=str(exc))
        daemon.shutdown()
        return 1
    while not stop.wait(0.5):
        pass
    daemon.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
