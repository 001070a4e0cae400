"""The simulated controller stands for hardware with a CPU of its own: it runs SCHED_FIFO when
permitted (root, CAP_SYS_NICE, RLIMIT_RTPRIO), else at normal priority."""

from __future__ import annotations

import os


def take_realtime(priority: int) -> bool:
    """SCHED_FIFO `priority` for every thread of this process (and those it starts after) when
    permitted and asked (> 0); whether it got it. Taken once the slow start is done: at the
    real-time priority that start held its CPU from every other real-time thread there."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return False
    _every_other_thread(os.SCHED_FIFO, priority)
    return True


def drop_realtime() -> None:
    """Every thread of this process back to normal priority: before the interpreter's teardown,
    which at SCHED_FIFO held the CPU from the other real-time threads on it (a rig stopped beside
    a running one starved that one's simulated controller past its 0.3 s)."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    _every_other_thread(os.SCHED_OTHER, 0)


def _every_other_thread(policy: int, priority: int) -> None:
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), policy, os.sched_param(priority))
        except (PermissionError, OSError):
            pass  # a thread that ended meanwhile
