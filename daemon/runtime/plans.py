"""The plans the supervisor keeps for `execute` (the newest LIMIT, each with its setpoint table,
under the ids p1, p2, ... in the order they were made), and whether one may start."""

from __future__ import annotations

import math
import threading
from collections import OrderedDict

import numpy as np

from daemon.core.pick import PickPlan
from daemon.rt.table import SetpointTable
from daemon.runtime.runs import StoredPlan
from daemon.runtime.state import RequestError
from daemon.runtime.status import deg


class PlanStore:
    LIMIT = 50  # the oldest beyond this are forgotten: `execute` of one names it unknown

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._plans: OrderedDict[str, StoredPlan] = OrderedDict()
        self._next = 1

    def add(self, plan: PickPlan, scene_key: tuple[str, int], label: str, table: SetpointTable) -> StoredPlan:
        """Keep a plan under a new id (its label, or the id itself)."""
        with self._lock:
            plan_id = f"p{self._next}"
            self._next += 1
            stored = StoredPlan(plan_id, plan, scene_key, label or plan_id, table)
            self._keep(stored)
        return stored

    def keep(self, stored: StoredPlan) -> None:
        """Keep a plan made elsewhere under its own id (a test's hand-made trajectory)."""
        with self._lock:
            self._keep(stored)

    def _keep(self, stored: StoredPlan) -> None:
        self._plans[stored.plan_id] = stored
        while len(self._plans) > self.LIMIT:
            self._plans.popitem(last=False)

    def get(self, plan_id: str) -> StoredPlan:
        """The plan of that id; RequestError `unknown_plan` naming the ids there are."""
        with self._lock:
            stored = self._plans.get(plan_id)
            if stored is None:
                known = ", ".join(self._plans) or "none"
                raise RequestError("unknown_plan", f"plan {plan_id!r} does not exist (known: {known})")
            return stored

    def newest(self, n: int) -> list[str]:
        """The ids of the n newest plans, oldest first."""
        with self._lock:
            return list(self._plans)[-n:]


def check_start(
    stored: StoredPlan, scene_key: tuple[str, int], here_rad: np.ndarray | None, tolerance_deg: float
) -> None:
    """RequestError unless the plan is for the scene as it is (`scene_key`), starts where the arm
    is (`here_rad`: where it is held, or where the motion it goes behind ends) within the
    tolerance, and moves at all."""
    plan_id = stored.plan_id
    if stored.scene_key != scene_key:
        raise RequestError(
            "stale_plan",
            f"plan {plan_id} was made for scene {stored.scene_key[0]!r} version "
            f"{stored.scene_key[1]}; the current scene is {scene_key[0]!r} version {scene_key[1]}",
        )
    start = stored.plan.start_rad
    if here_rad is None or np.max(np.abs(start - here_rad)) > math.radians(tolerance_deg):
        raise RequestError(
            "stale_plan",
            f"plan {plan_id} starts at {deg(start)} deg but the arm is at "
            f"{deg(here_rad) if here_rad is not None else 'unknown'} deg (tolerance {tolerance_deg} deg)",
        )
    if len(stored.plan.waypoints_rad) < 2:
        raise RequestError("nothing_to_do", f"plan {plan_id} has no motion: the arm is already at its goal")
