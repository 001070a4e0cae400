"""The gripper as a pick cycle finds it: open, before anything is planned."""

from __future__ import annotations

from typing import TYPE_CHECKING

from daemon.runtime.state import RequestError

if TYPE_CHECKING:
    from daemon.runtime.cycle import CycleRunner


def open_first(runner: CycleRunner) -> None:
    """A cycle starts with the gripper open: one left closed by a stopped or faulted cycle (on a
    fruit, or on nothing) opens where the arm stands, before anything is planned. Queued on the
    controller a close from closed never moves the fingers, so it never completed: every cycle
    after one that faulted holding a fruit ended in the close's timeout (the program soak under
    line noise, bench.noisy_cycles)."""
    was = runner.sup.gripper_state
    if was in (None, "open", "opening"):
        return
    got = runner.sup.grip("open")
    runner.record("gripper_opened_at_start", was=was, outcome=got["outcome"])
    if got["outcome"] != "open":
        raise RequestError("fault", f"the gripper did not open at the cycle's start ({was} -> {got['outcome']})")
