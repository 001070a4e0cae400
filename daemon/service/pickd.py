"""pickd: the real-time daemon.

    pickd [--config FILE] [--socket PATH] [--record-dir DIR] [--state-dir DIR] [--check-config]

Starts the simulated MK2's process (the `sim` backend, the default), the real-time process
(daemon.rt.process: it opens the HAL named in the configuration and runs the tick), the planning
worker and the control socket, tells systemd READY=1, and serves until SIGTERM or SIGINT: then it
brings a moving arm to rest along its path, finishes the MCAP records, has the real-time process
close the HAL and exits 0. A real-time process that dies is a FAULT and is replaced. SIGHUP
reloads what can change without a restart (the scene file, the planner and motion settings, the
record retention).

After an unclean exit (a crash, SIGKILL, power loss) the next start comes up in FAULT: the
arm's state is unknown until a permitted user sends `reset` with the arm at rest.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from daemon.core.cycle import CycleSettings
from daemon.core.monitor import warm_up as warm_monitor
from daemon.core.scene import default_scene, load_scene
from daemon.rt import messages as m
from daemon.rt.cpus import keep_off, real_time_cpu
from daemon.rt.link import ProcessRt
from daemon.rt.table import warm_up as warm_tables
from daemon.runtime.cycle import CycleRunSettings
from daemon.runtime.planworker import PlanningWorker
from daemon.runtime.supervisor import MotionSettings, Supervisor
from daemon.service.config import load_config
from daemon.service.logs import configure_logging
from daemon.service.notify import Notifier
from daemon.service.retention import prune_records
from daemon.service.server import AccessPolicy, ControlApi, ControlServer
from hal import HardwareError, open_hardware
from hal.sim.fieldbus import SimulatedController
from mk2spec.errors import PickdError
from mk2spec.robot import default_profile, load_profile


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pickd", description="pickd: plans and executes MK2 picks")
    ap.add_argument("--config", help="configuration TOML (default /etc/pickd/pickd.toml if present)")
    ap.add_argument("--socket", help="control socket path (overrides the configuration)")
    ap.add_argument("--record-dir", help="directory for the MCAP records (overrides the configuration)")
    ap.add_argument("--state-dir", help="directory for pickd's state (overrides the configuration)")
    ap.add_argument("--check-config", action="store_true", help="validate the configuration and exit")
    return ap


def _motion_settings(cfg) -> MotionSettings:
    return MotionSettings(
        cfg.arrival_tolerance_deg,
        cfg.settle_timeout_s,
        cfg.start_tolerance_deg,
        cfg.record_dir,
        rate_hz=cfg.rate_hz,
        span_s=cfg.span_s,
        overrun_warning=cfg.max_consecutive_overruns,
        gripper_timeout_s=cfg.gripper_timeout_s,
    )


def _cycle_settings(cfg) -> CycleRunSettings:
    return CycleRunSettings(CycleSettings(**cfg.cycle), grasp_attempts=cfg.grasp_attempts)


class CrashMarker:
    """A file that exists while pickd runs: found at start, it means the last run did not end cleanly."""

    def __init__(self, state_dir: Path):
        self.path = Path(state_dir) / "running.json"

    def previous(self) -> str | None:
        try:
            data = json.loads(self.path.read_text())
            return f"pid {data.get('pid')} started {data.get('started')}"
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return "unknown"

    def mark(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps({"pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}))

    def clear(self) -> None:
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


class Daemon:
    """pickd's main process: the supervisor, the control server, the planning worker, the records;
    beside it the real-time process (daemon.rt.process) and, for the `sim` backend, the simulated
    controller's process (firmware_sim.fieldbus)."""

    RESTART_BACKOFF_S = (0.2, 0.5, 1.0, 2.0, 5.0)

    def __init__(self, cfg, log, config_path: str | None = None, overrides: dict | None = None):
        self.cfg, self.log = cfg, log
        self.config_path, self.overrides = config_path, overrides or {}
        # Before any thread or child starts (they inherit it): the rest of pickd off the real-time CPU.
        self.rt_cpu = real_time_cpu(cfg.rt_cpu, os.sched_getaffinity(0))
        self.cpus = keep_off(self.rt_cpu) if self.rt_cpu is not None else os.sched_getaffinity(0)
        self.notifier = Notifier()
        self.marker = CrashMarker(cfg.state_dir)
        crashed = self.marker.previous()
        self.profile = load_profile(cfg.profile_path) if cfg.profile_path else default_profile()
        self.scene = load_scene(cfg.scene_path) if cfg.scene_path else default_scene()
        self.backend_settings = _backend_settings(cfg)
        open_hardware(cfg.hal_backend, self.profile, self.backend_settings)  # bad settings fail here, clearly
        self.sim: SimulatedController | None = None
        self.worker = PlanningWorker(
            cfg.profile_path, cfg.margin_m, cfg.budget_s, cfg.wall_limit_s, cfg.planner_nice, cfg.optimize_rounds
        )
        fault = f"restarted after an unclean exit ({crashed}); reset once the arm is at rest" if crashed else None
        self.supervisor = Supervisor(
            self.profile, self.scene, self.worker, _motion_settings(cfg), log, start_in_fault=fault
        )
        self.supervisor.cycle_settings = _cycle_settings(cfg)
        self.supervisor.on_state = self.notifier.status
        self.supervisor.on_record_closed = lambda path: self._prune()
        self.supervisor.on_tick = self.notifier.loop_alive
        self.rt: ProcessRt | None = None
        self._ready = threading.Event()
        self._start_error: str | None = None
        self._stopping = False
        self._restarts = 0
        self._replace_rt = False
        self._sim_closed = False
        self.server: ControlServer | None = None
        self.view = None  # the live view (daemon.service.viz), when [viz] enabled
        if crashed:
            log.warning("unclean_exit_detected", previous=crashed)

    def _prune(self) -> None:
        deleted = prune_records(self.cfg.record_dir, self.cfg.keep_days, self.cfg.max_files)
        if deleted:
            self.log.info("records_pruned", deleted=len(deleted))

    def _init(self, start_fault: str | None) -> m.Init:
        backend, settings = self.cfg.hal_backend, self.backend_settings
        if self.sim is not None:
            backend, settings = "sim-fieldbus", self.sim.hal_settings
        return m.Init(
            str(self.cfg.profile_path) if self.cfg.profile_path else None,
            backend,
            settings,
            self.cfg.rate_hz,
            self.cfg.realtime_priority,
            self.supervisor.settings.realtime(),
            start_fault,
            self.cfg.lock_memory,
            self.rt_cpu,
        )

    def _on_event(self, ev: m.Event) -> None:
        if ev.name == "ready":
            self._ready.set()
        elif ev.name == "start_failed":
            self._start_error = ev.fields.get("error", "unknown")
            self._ready.set()
        self.supervisor.on_rt_event(ev)

    def _rt_exited(self, rc: int) -> None:
        """The real-time process ended without being asked: FAULT, and another one in its place."""
        why = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
        reason = f"rt: the real-time process died ({why})"
        self.log.error("rt_died", returncode=rc, restarts=self._restarts)
        self.supervisor.rt_lost(reason)
        if self._stopping or not self._ready.is_set() or self._start_error:
            return
        delay = self.RESTART_BACKOFF_S[min(self._restarts, len(self.RESTART_BACKOFF_S) - 1)]
        if self._replace_rt:  # replaced on purpose (a new simulated controller): at once
            self._replace_rt, delay = False, 0.0
        else:
            self._restarts += 1

        def restart() -> None:
            time.sleep(delay)
            if not self._stopping:
                self.rt.start(self._init(reason))
                self.log.info("rt_restarted", pid=self.rt.pid, restarts=self._restarts)

        threading.Thread(target=restart, name="rt-restart", daemon=True).start()

    def _rt_stalled(self, age_s: float) -> None:
        self.log.error("rt_stalled", age_s=round(age_s, 3))
        self.supervisor.fault(f"rt: the real-time loop has not ticked for {age_s:.2f} s")

    def _new_sim(self, initial_deg=None) -> SimulatedController:
        settings = dict(self.backend_settings)
        if initial_deg is not None:
            settings["initial_deg"] = list(initial_deg)
        return SimulatedController(
            str(self.cfg.profile_path) if self.cfg.profile_path else None,
            settings,
            priority=max(self.cfg.realtime_priority - 1, 0),
            cpu=self.rt_cpu,
        )

    def _watch_sim(self) -> None:
        """The simulated controller's process dying (killed, crashed) is a controller power-cycled:
        the real-time process has already faulted on the lost link; a new controller starts where
        the arm was last measured, and a new real-time process on its link, still in FAULT, so the
        operator's reset (and nothing else) lets the arm move again."""
        # This thread lives until the controller is closed: a simulated controller dies with the
        # thread that started it (PR_SET_PDEATHSIG), and this one starts its replacements.
        while not self._sim_closed:
            time.sleep(0.2)
            sim = self.sim
            if sim is None or sim.proc.poll() is None or self._stopping:
                continue
            self.log.error("sim_exited", returncode=sim.proc.returncode)
            where = self.supervisor.status().get("position_deg")
            self.sim = self._new_sim(where)
            self.rt.pass_fds = self.sim.pass_fds
            reason = "sim: the simulated controller's process died; it was started again"
            self.supervisor.fault(reason)
            self._replace_rt = True
            old = self.rt.proc
            if old is not None and old.poll() is None:
                old.terminate()  # _rt_exited starts its successor on the new controller's link
            else:
                self.rt.start(self._init(reason))
            sim.close(timeout_s=0.5)
            self.log.info("sim_restarted", pid=self.sim.proc.pid)

    def start(self) -> None:
        if self.cfg.hal_backend == "sim":
            self.sim = self._new_sim()
            threading.Thread(target=self._watch_sim, name="sim-watch", daemon=True).start()
        self.rt = ProcessRt(
            self._init(self.supervisor.fault_reason),
            self.profile.dof,
            self.supervisor.on_rt_tick,
            self._on_event,
            self._rt_exited,
            self._rt_stalled,
            self.cfg.dead_after_s,
            pass_fds=self.sim.pass_fds if self.sim is not None else (),
        )
        self.supervisor.rt = self.rt
        self.rt.start()
        # The planning worker's kernels load in its process while this one loads the tables' and
        # the path monitor's (side by side: each ~1-2 s on a slow machine's cold start, none
        # charged to a plan or to a stop for a scene that blocks the path ahead).
        warming = self.worker.start_warm_up()
        warm_tables()
        warm_monitor(self.profile)
        warming.result(timeout=60.0)
        if not self._ready.wait(30.0) or self._start_error:
            raise HardwareError(self._start_error or "the real-time process did not start")
        self.log.info("hal_active", backend=self.cfg.hal_backend)
        self._prune()
        self.marker.mark()
        deadline = time.monotonic() + 10
        while self.supervisor.hold_rad is None and time.monotonic() < deadline:
            time.sleep(0.005)
        if self.supervisor.hold_rad is None:
            raise HardwareError("the real-time loop did not start ticking")
        if self.cfg.viz_enabled:
            self._start_live_view()
        api = ControlApi(self.supervisor, self.log, AccessPolicy(self.cfg.permitted_groups))
        self.server = ControlServer(
            self.cfg.socket_path,
            api,
            group=self.cfg.socket_group,
            max_clients=self.cfg.max_clients,
            idle_timeout_s=self.cfg.idle_timeout_s,
        )
        self.server.serve_in_thread()
        self.notifier.ready(self.supervisor.describe_state())
        info = self.supervisor.rt_info
        self.log.info(
            "ready",
            socket=str(self.cfg.socket_path),
            records=str(self.cfg.record_dir),
            scene=self.scene.name,
            rate_hz=self.cfg.rate_hz,
            rt_pid=info.get("pid"),
            scheduling=info.get("scheduling"),
            memory=info.get("memory"),
            cpu_latency=info.get("cpu_latency"),
            rt_cpu=self.rt_cpu,
            pickd_cpus=sorted(self.cpus),
            state=self.supervisor.describe_state(),
            systemd=self.notifier.enabled,
            watchdog_interval_ms=self.notifier.watchdog_interval_ns / 1e6,
        )

    def reload(self) -> None:
        """SIGHUP: the scene file, planner and motion settings, retention. The rest needs a restart."""
        try:
            new = load_config(self.config_path)
            if self.overrides:
                new = replace(new, **self.overrides)
        except PickdError as exc:
            self.log.error("reload_failed", error=str(exc))
            return
        old = self.cfg
        for key in (
            "hal_backend",
            "hal_settings",
            "rate_hz",
            "realtime_priority",
            "socket_path",
            "profile_path",
            "socket_group",
            "permitted_groups",
            "max_clients",
            "state_dir",
            "dead_after_s",
            "lock_memory",
            "rt_cpu",
        ):
            if getattr(new, key) != getattr(old, key):
                self.log.warning("reload_needs_restart", key=key)
        try:
            scene = load_scene(new.scene_path) if new.scene_path else default_scene()
            self.supervisor.set_scene(scene, scene.to_dict())
        except PickdError as exc:
            self.log.error("reload_scene_refused", error=str(exc))
        planner_keys = ("margin_m", "budget_s", "wall_limit_s", "planner_nice", "optimize_rounds")
        if any(getattr(new, k) != getattr(old, k) for k in planner_keys):
            old_worker = self.worker
            self.worker = PlanningWorker(
                new.profile_path, new.margin_m, new.budget_s, new.wall_limit_s, new.planner_nice, new.optimize_rounds
            )
            self.supervisor.worker = self.worker
            old_worker.shutdown()
        self.cfg = replace(
            old,
            scene_path=new.scene_path,
            margin_m=new.margin_m,
            budget_s=new.budget_s,
            wall_limit_s=new.wall_limit_s,
            planner_nice=new.planner_nice,
            optimize_rounds=new.optimize_rounds,
            arrival_tolerance_deg=new.arrival_tolerance_deg,
            settle_timeout_s=new.settle_timeout_s,
            start_tolerance_deg=new.start_tolerance_deg,
            record_dir=new.record_dir,
            keep_days=new.keep_days,
            max_files=new.max_files,
            max_consecutive_overruns=new.max_consecutive_overruns,
            cycle=new.cycle,
            grasp_attempts=new.grasp_attempts,
            gripper_timeout_s=new.gripper_timeout_s,
        )
        self.supervisor.configure(_motion_settings(self.cfg))
        self.supervisor.cycle_settings = _cycle_settings(self.cfg)  # from the next cycle on
        self.log.info("reloaded", scene=self.supervisor.scene.name, version=self.supervisor.scene_version)

    def _start_live_view(self) -> None:
        from daemon.service.viz import LiveView

        cfg = self.cfg
        try:
            self.view = LiveView(
                self.profile, lambda: self.supervisor.scene, cfg.viz_host, cfg.viz_port, cfg.viz_rate_hz, self.log
            )
        except Exception as exc:  # noqa: BLE001 - the SDK's own error type (a port in use, a bad host)
            raise HardwareError(f"viz: cannot serve on {cfg.viz_host}:{cfg.viz_port}: {exc}") from None
        self.supervisor.observer = self.view
        self.log.info("live_view", url=f"ws://{cfg.viz_host}:{self.view.port}", rate_hz=cfg.viz_rate_hz)

    def shutdown(self) -> None:
        self.notifier.stopping()
        self._stopping = True
        sup = self.supervisor
        if sup.run is not None and self.rt is not None and self.rt.alive:
            self.log.info("shutdown_stopping_arm", state=sup.state.value)
            sup.stop()
            deadline = time.monotonic() + 15.0
            while sup.run is not None and time.monotonic() < deadline and self.rt.alive:
                time.sleep(0.01)
        if self.server is not None:
            self.server.close()
        if self.view is not None:
            self.supervisor.observer = None
            self.view.close()
        # No request comes any more: the planning worker's process ends beside the rest (its
        # interpreter's teardown is most of a stop's time otherwise).
        took: dict[str, float] = {}
        worker_done = threading.Thread(target=_timed, args=(self.worker.shutdown, took, "worker_s"), name="worker-stop")
        worker_done.start()
        t = time.monotonic()
        if self.rt is not None:
            rc = self.rt.shutdown()
            if rc not in (0, None):
                self.log.error("rt_exit", returncode=rc)
        sup.join_records()
        took["rt_and_records_s"] = time.monotonic() - t
        if self.sim is not None:
            _timed(self.sim.close, took, "sim_s")
        self._sim_closed = True
        worker_done.join()
        self.marker.clear()
        self.notifier.close()
        self.log.info("stopped", **{k: round(v, 3) for k, v in took.items()})


def _timed(fn, took: dict[str, float], name: str) -> None:
    t = time.monotonic()
    fn()
    took[name] = time.monotonic() - t


# Backends that take one message per tick: their rate is the loop's (what one tick sends).
_PER_TICK = {"mk2": "one setpoint frame per tick", "canopen": "one SYNC per tick"}


def _backend_settings(cfg) -> dict:
    """The backend's settings; a streaming backend streams at the loop's rate."""
    settings = dict(cfg.hal_settings)
    per_tick = _PER_TICK.get(cfg.hal_backend)
    if per_tick and (cfg.hal_backend != "mk2" or settings.get("mode", "stream") == "stream"):
        rate = settings.setdefault("rate_hz", cfg.rate_hz)
        if rate != cfg.rate_hz:
            raise ValueError(
                f"hal.{cfg.hal_backend}.rate_hz {rate:g} Hz must equal loop.rate_hz {cfg.rate_hz:g} Hz ({per_tick})"
            )
    return settings


def check_config(cfg) -> None:
    """Everything the daemon would load, loaded: the profile, the scene, the backend's settings."""
    profile = load_profile(cfg.profile_path) if cfg.profile_path else default_profile()
    scene = load_scene(cfg.scene_path) if cfg.scene_path else default_scene()
    from daemon.core.collision import CollisionWorld

    CollisionWorld(profile, scene, cfg.margin_m)
    open_hardware(cfg.hal_backend, profile, _backend_settings(cfg))  # the sim backend checks its SimParams


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    log = configure_logging()
    overrides = {}
    if args.socket:
        overrides["socket_path"] = Path(args.socket)
    if args.record_dir:
        overrides["record_dir"] = Path(args.record_dir)
    if args.state_dir:
        overrides["state_dir"] = Path(args.state_dir)
    try:
        cfg = load_config(args.config)
        if overrides:
            cfg = replace(cfg, **overrides)
        if args.check_config:
            check_config(cfg)
            print(f"pickd: configuration {cfg.source} is valid")
            return 0
        daemon = Daemon(cfg, log, args.config, overrides)
    except (PickdError, ValueError) as exc:
        print(f"pickd: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    hup = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGHUP, lambda *_: hup.set())
    try:
        daemon.start()
    except (PickdError, HardwareError, OSError) as exc:
        log.error("start_failed", error=str(exc))
        daemon.shutdown()
        return 1
    while not stop.wait(0.2):
        if hup.is_set():
            hup.clear()
            daemon.reload()
    daemon.shutdown()
    _exit_without_teardown(0)
    return 0


def _exit_without_teardown(rc: int) -> None:
    """Everything is closed by here. The threads that are not daemons are waited for and the atexit
    handlers run (multiprocessing's among them: they remove the planning pool's semaphores), as a
    normal exit would; then the process ends without the interpreter's own teardown of its modules
    (~0.45 s here, numba's and fcl's objects), which a restart by systemd would wait out."""
    for t in threading.enumerate():
        if t is not threading.current_thread() and not t.daemon:
            t.join(5.0)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(rc)


if __name__ == "__main__":
    sys.exit(main())
