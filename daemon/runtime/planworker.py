"""Planning in a worker process, so that no planning ever delays a tick (the GIL).

The worker runs at nice 0 by default (`[planner] nice`): the cart's vision system runs beside
pickd at normal priority, and a planner below it would starve whenever vision is busy. The
planner's budget counts its own CPU time; `wall_limit_s` bounds the wall clock as well.

The worker keeps one PickPlanner (fcl world) per scene version; the daemon sends the scene's
file-format mapping with each request, and the worker rebuilds only when the version changes.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from daemon.runtime.state import RequestError

_PLANNERS: dict = {}
_PROFILE = None
_SETTINGS: dict = {}


def _die_with_parent() -> None:
    """A worker must not outlive pickd (a SIGKILLed daemon cannot shut its pool down)."""
    parent = os.getppid()
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:  # where prctl is unavailable
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _init(
    profile_path: str | None,
    margin_m: float,
    budget_s: float,
    nice: int = 0,
    wall_limit_s: float | None = None,
    optimize_rounds: int = 16,
) -> None:
    global _PROFILE, _SETTINGS
    _die_with_parent()
    if nice:
        os.nice(nice)
    from mk2spec.robot import default_profile, load_profile

    _PROFILE = load_profile(profile_path) if profile_path else default_profile()
    _SETTINGS = {"margin_m": margin_m, "budget_s": budget_s, "wall_limit_s": wall_limit_s, "rounds": optimize_rounds}
    from daemon.core.collision import CollisionWorld
    from daemon.core.line_validator import MotionValidator
    from daemon.core.pick import compile_hot_paths
    from daemon.core.scene import default_scene

    # The compiled kernel and TOPP passes load (or compile, the first time on a machine) here, at
    # start-up, not in the first plan's budget.
    compile_hot_paths(MotionValidator(CollisionWorld(_PROFILE, default_scene())))
    _warm_cycle_planning()


def _warm_cycle_planning() -> None:
    """One pick cycle's ordering and first fruit on the default scene, at start-up: the first
    calls of the cycle's planning (its worlds, the IK, the ordering, the search) cost ~30 ms more
    than later ones (plant-0, two runs: 67 and 82 ms of ordering and first fruit cold, 36 and 53
    warm), and a cycle's first plan is the one the arm waits for. A profile that cannot pick the
    default scene skips it: a warm-up never keeps the worker from starting."""
    from daemon.core.cycle import CyclePlanner
    from daemon.core.scene import default_scene

    scene = default_scene()
    names = tuple(f.name for f in scene.fruits)
    try:
        planner = CyclePlanner(_PROFILE, scene, _SETTINGS["margin_m"], _aca_settings())
        order, _, _ = planner.estimate(_PROFILE.home_rad, names)
        if order:
            planner.plan_fruit(_PROFILE.home_rad, order[0], tuple(n for n in names if n != order[0]))
    except Exception:  # noqa: BLE001 - what it warms is planned again when asked for, with its own errors
        pass


def _aca_settings():
    """The planner's settings from the worker's start-up arguments."""
    from daemon.core.plan import AcaSettings

    s = _SETTINGS
    return AcaSettings(time_budget_s=s["budget_s"], wall_limit_s=s["wall_limit_s"], optimize_rounds=s["rounds"])


def _plan(scene_key: tuple[str, int], scene_dict: dict, start_rad: np.ndarray, target, seed: int, motion="smooth"):
    return _planner(scene_key, scene_dict).plan(start_rad, target, seed, motion)


def _plan_handover(scene_key: tuple[str, int], scene_dict: dict, here, tangent, x0: float, target, bounds, seed: int):
    from daemon.core.handover import plan_handover

    return plan_handover(_planner(scene_key, scene_dict), here, tangent, x0, target, bounds, seed)


def _planner(scene_key: tuple[str, int], scene_dict: dict):
    """The scene's PickPlanner (one scene at a time: the newest)."""
    from daemon.core.pick import PickPlanner
    from daemon.core.scene import parse_scene

    planner = _PLANNERS.get(scene_key)
    if planner is None:
        _PLANNERS.clear()  # one scene at a time: the newest
        planner = PickPlanner(
            _PROFILE,
            parse_scene(scene_dict, scene_key[0]),
            _SETTINGS["margin_m"],
            _aca_settings(),
        )
        _PLANNERS[scene_key] = planner
    return planner


_CYCLE_PLANNERS: dict = {}


def _cycle_planner(scene_key: tuple[str, int], scene_dict: dict, cycle):
    """One CyclePlanner (its worlds: fruits left, fruit attached) per scene version and settings:
    the picks of one plant reuse its worlds and planners."""
    from daemon.core.cycle import CyclePlanner
    from daemon.core.scene import parse_scene

    key = (scene_key, cycle)
    planner = _CYCLE_PLANNERS.get(key)
    if planner is None:
        _CYCLE_PLANNERS.clear()
        planner = CyclePlanner(
            _PROFILE,
            parse_scene(scene_dict, scene_key[0]),
            _SETTINGS["margin_m"],
            _aca_settings(),
            cycle,
        )
        _CYCLE_PLANNERS[key] = planner
    return planner


def _cycle_order(scene_key, scene_dict, cycle, start_rad, names):
    return _cycle_planner(scene_key, scene_dict, cycle).estimate(start_rad, tuple(names))


def _plan_fruit(scene_key, scene_dict, cycle, start_rad, name, left, seed):
    return _cycle_planner(scene_key, scene_dict, cycle).plan_fruit(start_rad, name, tuple(left), seed)


def _plan_fruit_start(scene_key, scene_dict, cycle, start_rad, name, left, seed):
    return _cycle_planner(scene_key, scene_dict, cycle).plan_fruit_start(start_rad, name, tuple(left), seed)


def _finish_fruit(scene_key, scene_dict, cycle, begun, left):
    return _cycle_planner(scene_key, scene_dict, cycle).finish_fruit(begun, tuple(left))


def _ping() -> bool:
    return True


class PlanningWorker:
    """The worker process behind a future per request. A worker that dies (killed, out of
    memory) fails the requests it had with RequestError `planner_failed`, and the next request
    starts a new one: pickd keeps planning."""

    def __init__(
        self,
        profile_path: str | Path | None,
        margin_m: float,
        budget_s: float,
        wall_limit_s: float | None = None,
        nice: int = 0,
        optimize_rounds: int = 16,
    ):
        self._initargs = (
            str(profile_path) if profile_path else None,
            margin_m,
            budget_s,
            nice,
            wall_limit_s,
            optimize_rounds,
        )
        self._lock = threading.Lock()
        # Set when the pool it belongs to is replaced or shut down: that worker's parent thread ends
        # (one thread per worker that ever lived was the campaign's ~300 kB per killed worker).
        self._pool_over = threading.Event()
        self.restarts = 0
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("spawn")  # never fork a process that runs threads
        return ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_init, initargs=self._initargs)

    def _respawn(self) -> None:
        """A new pool, its worker started from a thread that lives as long as pickd: a worker dies
        with the thread that started it (PR_SET_PDEATHSIG), and requests come on threads that end."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool_over.set()  # the dead worker's parent thread, if it had one, ends
        pool, over = self._new_pool(), threading.Event()
        self._pool, self._pool_over = pool, over
        self.restarts += 1
        started = threading.Event()

        def start() -> None:
            pool.submit(_ping)
            started.set()
            over.wait()  # the new worker's parent thread, until its pool is replaced or shut down

        threading.Thread(target=start, name="planner-worker-parent", daemon=True).start()
        started.wait(10.0)

    def _submit(self, fn, *args) -> Future:
        with self._lock:
            try:
                inner = self._pool.submit(fn, *args)
            except BrokenProcessPool:
                self._respawn()
                inner = self._pool.submit(fn, *args)
        outer: Future = Future()

        def relay(f: Future) -> None:
            exc = f.exception()
            if isinstance(exc, BrokenProcessPool):
                outer.set_exception(
                    RequestError("planner_failed", "the planning worker died during this request; ask again")
                )
            elif exc is not None:
                outer.set_exception(exc)
            else:
                outer.set_result(f.result())

        inner.add_done_callback(relay)
        return outer

    def start_warm_up(self) -> Future:
        """The worker's kernels compiled or loaded from the cache, in its process: done when the
        future is (pickd's start overlaps it with its own warm-up)."""
        return self._submit(_ping)

    def warm_up(self, timeout_s: float = 60.0) -> None:
        self.start_warm_up().result(timeout=timeout_s)

    def submit(self, scene_key, scene_dict, start_rad, target, seed: int, motion: str = "smooth") -> Future:
        return self._submit(_plan, scene_key, scene_dict, np.asarray(start_rad, dtype=float), target, seed, motion)

    def submit_handover(self, scene_key, scene_dict, here, tangent, x0, target, bounds, seed: int = 0) -> Future:
        """A plan from a running motion's hand-over state (daemon.core.handover)."""
        return self._submit(_plan_handover, scene_key, scene_dict, here, tangent, x0, target, bounds, seed)

    def submit_order(self, scene_key, scene_dict, cycle, start_rad, names) -> Future:
        """The pick cycle's order: (names in order, skipped, estimate_s) (daemon.core.cycle)."""
        return self._submit(_cycle_order, scene_key, scene_dict, cycle, np.asarray(start_rad, float), names)

    def submit_fruit(self, scene_key, scene_dict, cycle, start_rad, name, left, seed) -> Future:
        """One fruit's cycle (daemon.core.cycle.FruitCycle) from start_rad, `left` still on the plant."""
        return self._submit(
            _plan_fruit, scene_key, scene_dict, cycle, np.asarray(start_rad, float), name, tuple(left), seed
        )

    def submit_fruit_start(self, scene_key, scene_dict, cycle, start_rad, name, left, seed) -> Future:
        """A fruit's steps up to its retreat (daemon.core.cycle.FruitStart); submit_fruit_finish the rest."""
        return self._submit(
            _plan_fruit_start, scene_key, scene_dict, cycle, np.asarray(start_rad, float), name, tuple(left), seed
        )

    def submit_fruit_finish(self, scene_key, scene_dict, cycle, begun, left) -> Future:
        """The rest of a fruit begun with submit_fruit_start: its FruitCycle."""
        return self._submit(_finish_fruit, scene_key, scene_dict, cycle, begun, tuple(left))

    def worker_pids(self) -> list[int]:
        """The worker processes now (for the reliability campaign's checks)."""
        return [p.pid for p in (self._pool._processes or {}).values()]  # noqa: SLF001

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)  # a running plan ends within its budget
        self._pool_over.set()


class InlinePlanningWorker:
    """The same interface, planning in the calling thread (tests, benchmarks of the loop alone)."""

    def __init__(
        self, profile_path: str | Path | None, margin_m: float, budget_s: float, wall_limit_s: float | None = None
    ):
        _init(str(profile_path) if profile_path else None, margin_m, budget_s, 0, wall_limit_s)

    def start_warm_up(self) -> Future:
        return self._call(_ping)

    def warm_up(self, timeout_s: float = 0.0) -> None:
        pass

    @staticmethod
    def _call(fn, *args) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # delivered through the future, as from the process pool
            future.set_exception(exc)
        return future

    def submit(self, scene_key, scene_dict, start_rad, target, seed, motion: str = "smooth") -> Future:
        return self._call(_plan, scene_key, scene_dict, np.asarray(start_rad, dtype=float), target, seed, motion)

    def submit_handover(self, scene_key, scene_dict, here, tangent, x0, target, bounds, seed: int = 0) -> Future:
        return self._call(_plan_handover, scene_key, scene_dict, here, tangent, x0, target, bounds, seed)

    def submit_order(self, scene_key, scene_dict, cycle, start_rad, names) -> Future:
        return self._call(_cycle_order, scene_key, scene_dict, cycle, np.asarray(start_rad, float), names)

    def submit_fruit(self, scene_key, scene_dict, cycle, start_rad, name, left, seed) -> Future:
        return self._call(_plan_fruit, scene_key, scene_dict, cycle, np.asarray(start_rad, float), name, left, seed)

    def submit_fruit_start(self, scene_key, scene_dict, cycle, start_rad, name, left, seed) -> Future:
        return self._call(
            _plan_fruit_start, scene_key, scene_dict, cycle, np.asarray(start_rad, float), name, left, seed
        )

    def submit_fruit_finish(self, scene_key, scene_dict, cycle, begun, left) -> Future:
        return self._call(_finish_fruit, scene_key, scene_dict, cycle, begun, left)

    def shutdown(self) -> None:
        pass
