"""Path post-processing: drop the waypoints that are not needed, place the free joints.

Every waypoint is a stop of the arm and costs the settle time (0.2 s on the MK2), so a
waypoint goes whenever the straight line that skips it is free.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from daemon.core.line_validator import MotionValidator


def remove_waypoints(path_rad: np.ndarray, validator: MotionValidator) -> np.ndarray:
    """Greedy: from each kept waypoint jump to the farthest later one reachable by a free line.

    This drops every Theta^{k+1} for which Theta^k -> Theta^{k+2} is free, and more: the kept
    waypoint jumps as far ahead as one line allows. Exact repeats are dropped first.
    """
    path = [np.asarray(path_rad[0], dtype=float)]
    for q in path_rad[1:]:
        if np.any(np.abs(q - path[-1]) > 1e-12):
            path.append(np.asarray(q, dtype=float))
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        for j in range(len(path) - 1, i, -1):
            if j == i + 1 or validator.is_free(path[i], path[j]):
                out.append(path[j])
                i = j
                break
    return np.stack(out)


def tighten_via_points(
    path_rad: np.ndarray,
    validator: MotionValidator,
    motion_time: Callable[[np.ndarray], float],
    passes: int = 2,
    pulls: tuple[float, ...] = (0.5, 0.25, 0.125),
) -> np.ndarray:
    """Pull each via point towards the midpoint of its neighbours while that saves motion time.

    Ariadne's Clew places landmarks as far as possible from each other, so its via points sit
    far out; every joint's travel through a via point shrinks (triangle inequality) as the via
    point moves towards the chord of its neighbours. For each via point the pulls are tried in
    order, and the first one that lowers the motion time with both adjacent lines free is kept;
    `passes` sweeps over the path, fewer when a sweep changes nothing. Deterministic.
    """
    path = [np.asarray(q, dtype=float) for q in path_rad]
    best = motion_time(np.stack(path))
    for _ in range(passes):
        improved = False
        for i in range(1, len(path) - 1):
            mid = 0.5 * (path[i - 1] + path[i + 1])
            for pull in pulls:
                via = path[i] + pull * (mid - path[i])
                trial = path[:i] + [via] + path[i + 1 :]
                t = motion_time(np.stack(trial))
                if t < best - 1e-9 and validator.is_free(path[i - 1], via) and validator.is_free(via, path[i + 1]):
                    path, best, improved = trial, t, True
                    break
        if not improved:
            break
    return np.stack(path)


def distribute_free_joints(
    path_rad: np.ndarray, free: np.ndarray, motion_time: Callable[[np.ndarray], float]
) -> np.ndarray:
    """Choose the free joints' values at the via points to minimise the motion time.

    A free joint (one that moves no collision capsule, like a gripper roll) can take any value at
    the via points without changing the path's validity. The candidates are: all of its move on
    one segment (for every segment), or spread in proportion to each segment's time; the fastest
    by `motion_time` wins. The endpoints are kept.
    """
    path = np.array(path_rad, dtype=float)
    n_seg = len(path) - 1
    if n_seg < 2 or not np.any(free):
        return path
    start, goal = path[0, free], path[-1, free]
    candidates = []
    for k in range(n_seg):  # the whole free move on segment k
        frac = np.zeros(n_seg + 1)
        frac[k + 1 :] = 1.0
        candidates.append(frac)
    other = path.copy()
    other[:, free] = start
    seg_time = np.array(
        [motion_time(other[k : k + 2]) if np.any(other[k] != other[k + 1]) else 0.0 for k in range(n_seg)]
    )
    if seg_time.sum() > 0:
        candidates.append(np.concatenate([[0.0], np.cumsum(seg_time) / seg_time.sum()]))
    best, best_t = path, np.inf
    for frac in candidates:
        trial = path.copy()
        trial[:, free] = start + frac[:, None] * (goal - start)
        if np.any(np.all(np.abs(np.diff(trial, axis=0)) <= 1e-12, axis=1)):
            continue  # a segment that would not move at all
        t = motion_time(trial)
        if t < best_t:
            best, best_t = trial, t
    return best
