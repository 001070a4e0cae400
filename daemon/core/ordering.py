"""The order in which to pick fruits: the open travelling-salesman path over estimated times.

`first_s[j]` is the time to pick fruit j first (from the arm's start, drop trip included) and
`after_s[i, j]` the time to pick j right after i (from i's drop, its drop trip included). The
cycle time of an order o is first_s[o0] + sum after_s[o(k-1), o(k)]. Exact by dynamic
programming over subsets (Held-Karp, O(2^n n^2)) up to `EXACT_UP_TO` fruits; beyond, nearest
neighbour from the best first fruit, improved by 2-opt (reversing a run of the order) until no
reversal pays.
"""

from __future__ import annotations

import numpy as np

EXACT_UP_TO = 10


def order_time_s(order: list[int], first_s: np.ndarray, after_s: np.ndarray) -> float:
    if not order:
        return 0.0
    return float(first_s[order[0]] + sum(after_s[a, b] for a, b in zip(order, order[1:], strict=False)))


def exact_order(first_s: np.ndarray, after_s: np.ndarray) -> list[int]:
    """Held-Karp over subsets: best[S][j] is the least time to pick the set S ending with j."""
    n = len(first_s)
    if n == 0:
        return []
    full = 1 << n
    best = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int64)
    for j in range(n):
        best[1 << j, j] = first_s[j]
    for subset in range(1, full):
        row = best[subset]
        for j in range(n):
            if not subset >> j & 1 or not np.isfinite(row[j]):
                continue
            rest = ~subset & (full - 1)
            k = rest
            while k:
                low = k & -k
                nxt = low.bit_length() - 1
                cand = row[j] + after_s[j, nxt]
                s2 = subset | low
                if cand < best[s2, nxt]:
                    best[s2, nxt] = cand
                    parent[s2, nxt] = j
                k ^= low
    last = int(np.argmin(best[full - 1]))
    order, subset = [], full - 1
    while last >= 0:
        order.append(last)
        prev = int(parent[subset, last])
        subset &= ~(1 << last)
        last = prev
    return order[::-1]


def heuristic_order(first_s: np.ndarray, after_s: np.ndarray) -> list[int]:
    """Nearest neighbour from the best first fruit, then 2-opt."""
    n = len(first_s)
    if n == 0:
        return []
    order = [int(np.argmin(first_s))]
    left = set(range(n)) - set(order)
    while left:
        here = order[-1]
        nxt = min(left, key=lambda j: after_s[here, j])
        order.append(nxt)
        left.remove(nxt)
    improved = True
    best = order_time_s(order, first_s, after_s)
    while improved:
        improved = False
        for i in range(n - 1):
            for k in range(i + 1, n):
                cand = order[:i] + order[i : k + 1][::-1] + order[k + 1 :]
                t = order_time_s(cand, first_s, after_s)
                if t < best - 1e-12:
                    order, best, improved = cand, t, True
    return order


def best_order(first_s, after_s) -> list[int]:
    """The pick order: exact up to EXACT_UP_TO fruits, the heuristic beyond."""
    first = np.asarray(first_s, dtype=float)
    after = np.asarray(after_s, dtype=float)
    if after.shape != (len(first), len(first)):
        raise ValueError(f"after_s: expected shape {(len(first), len(first))}, got {after.shape}")
    return exact_order(first, after) if len(first) <= EXACT_UP_TO else heuristic_order(first, after)
