"""A new scene while the arm moves (issue #31): the motion under way goes on where its path ahead
still certifies in the new scene; where it does not, the arm stops on its path and the motion is
planned again, from where it stopped to the same goal, and executed.

The check is the planner's own certificate (daemon.core.monitor: the whole curves ahead, the
kernel's bounds), run on the request's thread before anything else is done with the scene: from
the request's arrival, the time to the stop command is the scene's parsing, the new world's
construction and the check (the reply and the log say how long it took). Plans made for the old
scene go stale, as before; a scene while a pick cycle runs is refused (the cycle's motions are
planned and queued for its scene: stop it first).
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

from daemon.core.collision import CollisionWorld
from daemon.core.line_validator import MotionValidator
from daemon.core.monitor import Blocked, current_line, curves_ahead, first_blocked
from daemon.core.pick import JointTarget
from daemon.core.scene import Scene
from daemon.core.scene_edit import edit_scene
from daemon.runtime.state import RequestError, State
from mk2spec.errors import PickdError
from mk2spec.motion import MotionKind

if TYPE_CHECKING:
    from daemon.runtime.runs import MotionRun
    from daemon.runtime.supervisor import Supervisor

REPLAN_WAIT_S = 30.0  # for the stopped motion to end (at rest) before it is planned again


def blocked_ahead(world: CollisionWorld, runs: list[MotionRun], now_ns: int) -> Blocked | None:
    """The first curve ahead that no longer certifies in `world`: of the run under way from the
    line it is on, then of every run queued behind it, whole."""
    validator = MotionValidator(world)
    for i, run in enumerate(runs):
        motion = run.plan.plan.trajectory
        line = current_line(motion, (now_ns - run.start_ns) * 1e-9) if i == 0 else 0
        blocked = first_blocked(validator, curves_ahead(motion, line))
        if blocked is not None:
            return blocked
    return None


def update_scene(sup: Supervisor, put, remove, received_ns: int | None = None) -> dict[str, Any]:
    """The supervisor's `scene.update`: the scene with `put`'s items (added, or in place of the
    same name) and without `remove`'s (daemon.core.scene_edit), then as `scene.set`; the fruits
    picked since the scene was set stay picked. The reply adds `added`, `replaced`, `removed`."""
    received_ns = received_ns or time.monotonic_ns()
    with sup.scene_edits:
        with sup._lock:
            scene, scene_dict = sup.scene, sup.scene_dict
        new, new_dict, done = edit_scene(scene, scene_dict, put, remove)
        reply = set_scene(sup, new, new_dict, received_ns, keep_picked=True, op="scene.update")
    return {**reply, **done}


def set_scene(
    sup: Supervisor,
    scene: Scene,
    scene_dict: dict,
    received_ns: int | None = None,
    keep_picked: bool = False,
    op: str = "scene.set",
) -> dict[str, Any]:
    """The supervisor's `scene.set` (module docstring); `received_ns` when the request arrived;
    `keep_picked`: the fruits picked since the last scene.set stay off the plant (an update)."""
    received_ns = received_ns or time.monotonic_ns()
    world = CollisionWorld(sup.profile, scene)  # raises InputError for a scene the robot cannot stand in
    with sup._lock:
        if sup.cycle is not None and not sup.cycle.finished:
            raise RequestError("busy", f"{op} refused: pick cycle {sup.cycle.cycle_id} is running; stop it first")
        moving = sup.run is not None and sup.state == State.MOVING and not sup.run.stop_requested
        runs = [sup.run, *sup.queued_runs] if moving else []
        blocked = blocked_ahead(world, runs, sup.now_ns()) if runs else None
    if blocked is not None:
        sup.stop()
    checked_ns = time.monotonic_ns()
    with sup._lock:
        sup.scene, sup.scene_dict = scene, scene_dict
        sup.scene_version += 1
        if not keep_picked:
            sup.picked_fruits.clear()  # the new scene is the plant as it is now
        sup.record_event(
            "scene",
            name=scene.name,
            version=sup.scene_version,
            obstacles=len(scene.obstacle_names),
            fruits=len(scene.fruits),
            clouds={c.name: {"voxels": c.occupied_count, "resolution_m": c.resolution_m} for c in scene.clouds},
        )
        for run in runs[:1]:  # the run recording now: what the planner sees from here on
            if run.recorder is not None:
                run.recorder.scene_changed(sup.now_ns(), scene)
        reply: dict[str, Any] = {"name": scene.name, "version": sup.scene_version, "warning": None}
        if sup.hold_rad is not None and not runs:
            contact = world.contact(sup.hold_rad)
            if contact is not None:
                reply["warning"] = f"the arm's current configuration violates the new scene: {contact.describe()}"
        if runs:
            reply["path"] = "clear" if blocked is None else "blocked"
            reply["checked_after_s"] = round((checked_ns - received_ns) * 1e-9, 4)
        if blocked is not None:
            reply["blocked"] = blocked.describe()
            sup.record_event(
                "path_blocked",
                level="warning",
                plan_id=runs[0].plan.plan_id,
                where=blocked.describe(),
                received_ns=received_ns,
                stop_sent_ns=checked_ns,
            )
    if blocked is not None:
        threading.Thread(target=_plan_again, args=(sup, runs[0]), name="replan", daemon=True).start()
        reply["replan"] = "under way"
    return reply


def _plan_again(sup: Supervisor, run: MotionRun) -> None:
    """Once the stopped run has ended: a plan from where the arm is to the run's goal, executed."""
    was = run.plan
    try:
        sup.wait_result(was.plan_id, REPLAN_WAIT_S)
        motion = "smooth" if was.plan.trajectory.kind is MotionKind.SMOOTH else "stops"
        stored = sup.plan(JointTarget(run.goal_rad.copy()), label=f"{was.label or 'motion'} (replanned)", motion=motion)
        sup.execute(stored.plan_id)
    except (PickdError, TimeoutError) as exc:  # refused, no path, the worker late: said; the arm stays at rest
        sup.record_event("replan_failed", level="warning", plan_id=was.plan_id, reason=str(exc))
        return
    except Exception as exc:  # noqa: BLE001 - a bug: logged as one (as the server logs request_failed), at rest
        sup.record_event("replan_failed", level="error", plan_id=was.plan_id, reason=repr(exc))
        return
    sup.record_event("replanned", plan_id=was.plan_id, new_plan_id=stored.plan_id)
