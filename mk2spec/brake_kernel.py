"""The forward pass of mk2spec.row_buffer.brake_rows, compiled: from every row k at the planned
speed (x = sigma'^2 = 1), brake along the rows at A_i(x) = min_j (p_ij + r_ij x) until x reaches
0, counting the rows it takes. Imported by the host's side only (the drive's side, firmware_sim,
needs no compiler)."""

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
