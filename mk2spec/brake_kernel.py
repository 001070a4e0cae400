"""The brake's two passes (mk2spec.row_buffer), compiled: the host's forward one (`brake_rows`:
from every row k at the planned speed, x = sigma'^2 = 1, brake along the rows at
A_i(x) = min_j (p_ij + r_ij x) until x reaches 0, counting the rows it takes) and the drive's
backward one (`stop_room`: from the last row, the greatest x that still stops there). Imported
when first used; `warm_up` compiles them (or loads them compiled) ahead: a drive's model and
pickd's start call it, so no tick waits for the compiler."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _rate(p, r, i, x):
    a = np.inf
    for j in range(p.shape[1]):
        v = p[i, j] + r[i, j] * x
        if v < a:
            a = v
    return max(a, 0.0)


@njit(cache=True)
def forward_brake_rows(p, r, step_s):
    """need[k]: the rows a stop from row k takes (n - k: it runs into the end)."""
    n = p.shape[0]
    two_step, cap = 2.0 * step_s, 1.0 / (step_s * step_s)
    need = np.empty(n, dtype=np.int64)
    for k in range(n):
        need[k] = n - k
        x = 1.0
        for i in range(k, n - 1):
            a = min(_rate(p, r, i, x), cap)
            guess = max(x - two_step * a, 0.0)
            a = min(a, _rate(p, r, i, guess))
            x -= two_step * a
            if x <= 0.0:
                need[k] = i - k + 1
                break
    return need


@njit(cache=True)
def backward_stop_room(p, r, step_s):
    """x_max per row (mk2spec.row_buffer.stop_room's backward pass; the last row moving), capped
    once it reaches 1."""
    n = p.shape[0]
    two_step, cap = 2.0 * step_s, 1.0 / (step_s * step_s)
    room = np.empty(n)
    x = 0.0
    room[n - 1] = 0.0
    for i in range(n - 2, -1, -1):
        a = _rate(p, r, i, x)
        guess = min(x + two_step * a, 1.0)
        a = min(min(a, _rate(p, r, i, guess)), cap)
        x += two_step * a
        room[i] = x
        if x >= 1.0:
            for j in range(i):
                room[j] = x
            break
    return room


def warm_up() -> None:
    """Both passes compiled (or loaded from numba's cache) now, on a two-row buffer."""
    p, r = np.ones((2, 5)), np.zeros((2, 5))
    forward_brake_rows(p, r, 0.004)
    backward_stop_room(p, r, 0.004)
