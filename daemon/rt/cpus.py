"""Which CPU the real-time side runs on: one core of its own, the rest of pickd kept off it.

On this kind of machine (a VM: docs/benchmarks.md) the loop is seen waking late again and again
for ~150 ms, its own work normal and no steal counted; what holds its CPU then is not known from
inside the guest, but keeping pickd's own heavy work (planning, records, the server) off that CPU
halved the missed deadlines, measured. With `[loop] cpu`, the real-time process (and the simulated controller, which
stands for hardware with a CPU of its own) run on that CPU only; pickd's main process and its
planning worker run on the others. Other programs (the vision system) are not ours to place:
SCHED_FIFO puts the tick ahead of them on its CPU. On the cart, the systemd unit can give the
real-time CPU to pickd alone (CPUAffinity=, or isolcpus on the kernel's command line).
"""

from __future__ import annotations

import contextlib
import os

# Below the real-time loop's (loop.realtime_priority, 50 by default; on a CPU of its own anyway).
URGENT_PRIORITY = 10

AUTO, NONE = "auto", "none"


def real_time_cpu(setting: int | str, allowed: set[int], field: str = "loop.cpu") -> int | None:
    """The CPU for the real-time side, or None for no placement.

    `setting`: "auto" (the highest-numbered of the allowed CPUs, when there are two or more),
    "none", or a CPU number, which must be one of `allowed` (this process's affinity) and leave
    another for the rest of pickd."""
    if setting == NONE:
        return None
    if setting == AUTO:
        return max(allowed) if len(allowed) >= 2 else None
    if isinstance(setting, bool) or not isinstance(setting, int):
        raise ValueError(f'{field}: expected "auto", "none" or a CPU number, got {setting!r}')
    if setting not in allowed:
        raise ValueError(f"{field}: CPU {setting} is not one pickd may run on (allowed: {_cpus(allowed)})")
    if len(allowed) < 2:
        raise ValueError(f"{field}: CPU {setting} would leave no CPU for the rest of pickd (allowed: {_cpus(allowed)})")
    return setting


def _cpus(cpus: set[int]) -> str:
    return ", ".join(str(c) for c in sorted(cpus))


def keep_off(cpu: int) -> set[int]:
    """Move every thread of this process off `cpu` (threads started later inherit it); the set it
    runs on now."""
    rest = os.sched_getaffinity(0) - {cpu}
    _place_every_thread(rest)
    return rest


def run_on(cpu: int) -> None:
    """This process (all its threads, and those it starts later) on `cpu` only."""
    _place_every_thread({cpu})


@contextlib.contextmanager
def urgent(priority: int = URGENT_PRIORITY):
    """The calling thread at SCHED_FIFO `priority` for the block, when permitted (root,
    CAP_SYS_NICE, LimitRTPRIO), then back to normal; yields whether it got it. For a short piece
    of work with a deadline off the real-time process (a scene that may block the path ahead: its
    check and the stop within 20 ms), which beside CPU-bound processes at normal priority took
    ~35 ms instead of ~6 ms (CFS shares their CPU with them)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got = True
    except OSError:
        got = False
    try:
        yield got
    finally:
        if got:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def drop_realtime() -> None:
    """Every thread of this process back to normal priority (SCHED_OTHER): before the process's
    teardown, which at SCHED_FIFO held the CPU from the other real-time threads on it (a pickd
    stopped beside a running one starved that one's simulated controller past its 0.3 s)."""
    for tid in _threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:  # a thread that ended meanwhile
            pass


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _place_every_thread(cpus: set[int]) -> None:
    """sched_setaffinity acts on one thread: every thread of this process, each in turn."""
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that ended meanwhile
            pass
