"""Ariadne's Clew Algorithm (Bessiere, Ahuactzin, Talbi, Mazer 1993; Mazer et al. 1998).

The algorithm interleaves two searches:

* EXPLORE places a new landmark as far as possible from all existing ones, under the
  constraint that it is reached from an existing landmark by a collision-free straight line;
* SEARCH tries the straight line from each new landmark to the goal.

The path back through the landmarks' parents is the answer Theta^1..Theta^n (the paper's
eq. 9), made of straight lines (eq. 10) that the motion validator has proved free.

The original papers solve EXPLORE's "as far as possible" with a genetic algorithm over
Manhattan motions. Here the optimisation is a best-of-K random search over straight-line
extensions: K times, a random landmark is extended towards a random configuration until the
line would break the safety margin, backed off to keep clearance; the candidate farthest from
all landmarks (in the joint-space metric) becomes the next landmark. The clew grows from the
start; with `two_clews` a second clew grows from the goal and SEARCH also tries the lines from a
new landmark to the nearest landmarks of the other clew, which finds fruits deep between
plants much sooner. Everything is deterministic for a given seed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from daemon.core.line_validator import MotionValidator
from daemon.core.plan.space import JointSpace
from mk2spec.errors import NoPathError


@dataclass(frozen=True)
class AcaSettings:
    time_budget_s: float = 2.0  # the planner's own CPU time (time.thread_time): other load does not spend it
    wall_limit_s: float | None = None  # and the wall-clock time, where a caller needs a bound on that too
    max_landmarks: int = 500
    candidates_per_explore: int = 3  # K of the best-of-K EXPLORE step
    max_extension_s: float = 0.5  # longest EXPLORE line, in the metric (s of slowest-joint cruise)
    back_off: float = 0.85  # fraction of the free part of a line where the landmark is placed
    min_separation_s: float = 0.01  # a candidate closer than this to the landmarks adds nothing
    two_clews: bool = True
    connect_nearest: int = 2  # SEARCH lines to the other clew's nearest landmarks
    # After the first answer (daemon.core.pick.PickPlanner._optimize): answers from more seeds,
    # the fastest motion kept, while the last `optimize_window` rounds saved at least
    # `optimize_min_gain_s` of motion each, at most `optimize_rounds`, within `optimize_s` CPU.
    optimize_rounds: int = 16
    optimize_window: int = 4
    optimize_min_gain_s: float = 0.01
    optimize_s: float = 0.3


@dataclass(frozen=True)
class PlannerResult:
    path_rad: np.ndarray  # (n, dof) from start to goal
    landmarks: int
    line_checks: int
    elapsed_s: float  # wall clock
    cpu_s: float = 0.0  # the planner's own CPU time


class _Clew:
    """Landmarks with the index of the landmark each was reached from."""

    def __init__(self, root: np.ndarray, capacity: int):
        self.q = np.empty((capacity + 1, root.shape[0]))
        self.q[0] = root
        self.parent = np.full(capacity + 1, -1, dtype=np.int64)
        self.n = 1

    def add(self, q: np.ndarray, parent: int) -> int:
        self.q[self.n] = q
        self.parent[self.n] = parent
        self.n += 1
        return self.n - 1

    def chain(self, i: int) -> list[np.ndarray]:
        """Landmark i back to the root."""
        out = []
        while i >= 0:
            out.append(self.q[i])
            i = int(self.parent[i])
        return out


class AriadnesClew:
    def __init__(self, space: JointSpace, validator: MotionValidator, settings: AcaSettings = AcaSettings()):
        self.space = space
        self.validator = validator
        self.settings = settings

    def _line(self, a: np.ndarray, b: np.ndarray):
        """An EXPLORE line: how far it is free."""
        self._checks += 1
        return self.validator.check(a, b)

    def _connects(self, a: np.ndarray, b: np.ndarray) -> bool:
        """A SEARCH line: free or not (answered at its first conflict)."""
        self._checks += 1
        return self.validator.is_free(a, b)

    def _explore(self, clew: _Clew, others: list[_Clew], rng: np.random.Generator) -> int | None:
        """EXPLORE: add the best of K candidate landmarks to `clew`; None when none is useful."""
        s = self.settings
        best_q, best_parent, best_score = None, -1, s.min_separation_s
        for _ in range(s.candidates_per_explore):
            parent = int(rng.integers(clew.n))
            origin = clew.q[parent]
            target = self.space.sample(rng, like=origin)
            length = float(self.space.distance(origin, target))
            if length <= 0:
                continue
            if length > s.max_extension_s:
                target = origin + (target - origin) * (s.max_extension_s / length)
            res = self._line(origin, target)
            lam = 1.0 if res.free else s.back_off * res.lambda_free
            if lam <= 0:
                continue
            q = origin + lam * (target - origin)
            score = min(float(np.min(self.space.distance(q, c.q[: c.n]))) for c in [clew, *others])
            if score > best_score and (res.free or self.validator.is_state_valid(q)):
                best_q, best_parent, best_score = q, parent, score
        if best_q is None:
            return None
        return clew.add(best_q, best_parent)

    def solve(self, start_rad: np.ndarray, goal_rad: np.ndarray, seed: int = 0) -> PlannerResult:
        """A collision-free path of straight lines from start to goal (both must be valid)."""
        s = self.settings
        t0, c0 = time.perf_counter(), time.thread_time()
        wall_limit = math.inf if s.wall_limit_s is None else s.wall_limit_s
        self._checks = 0
        start = np.asarray(start_rad, dtype=float)
        goal = np.asarray(goal_rad, dtype=float)
        if self._connects(start, goal):  # SEARCH from the first landmark, the start itself
            return PlannerResult(
                np.stack([start, goal]), 1, self._checks, time.perf_counter() - t0, time.thread_time() - c0
            )
        rng = np.random.default_rng(seed)
        forward = _Clew(start, s.max_landmarks)
        backward = _Clew(goal, s.max_landmarks)
        grow_forward = True
        while (
            forward.n + backward.n < s.max_landmarks
            and time.thread_time() - c0 < s.time_budget_s
            and time.perf_counter() - t0 < wall_limit
        ):
            clew, other = (forward, backward) if grow_forward or not s.two_clews else (backward, forward)
            grow_forward = not grow_forward
            new = self._explore(clew, [other] if s.two_clews else [], rng)
            if new is None:
                continue
            q = clew.q[new]
            # SEARCH: the line from the new landmark to the goal (the other clew's root) and,
            # with two clews, to the other clew's nearest landmarks.
            targets = [0]
            if s.two_clews and other.n > 1:
                near = np.argsort(self.space.distance(q, other.q[: other.n]))
                targets += [int(i) for i in near[: s.connect_nearest] if i != 0]
            for j in targets:
                if self._connects(q, other.q[j]):
                    head, tail = clew.chain(new), other.chain(j)
                    path = head[::-1] + tail if clew is forward else tail[::-1] + head
                    return PlannerResult(
                        np.stack(path),
                        forward.n + backward.n,
                        self._checks,
                        time.perf_counter() - t0,
                        time.thread_time() - c0,
                    )
        elapsed, cpu = time.perf_counter() - t0, time.thread_time() - c0
        limit = (
            f"wall-clock limit: {elapsed:.3f} s of {wall_limit:.3f} s ({cpu:.3f} s CPU)"
            if elapsed >= wall_limit
            else f"budget: {cpu:.3f} s CPU of {s.time_budget_s:.3f} s ({elapsed:.3f} s wall clock)"
        )
        raise NoPathError(
            f"no collision-free path within the {limit}, {forward.n + backward.n} landmarks, {self._checks} line checks"
        )
