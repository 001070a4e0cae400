"""The tick's gripper watch (daemon/rt/gripper_watch.py) on a queued action: the controller runs it
with no word from the host, so a state in the action's goal counts only once the host knows the
movement was this action's own: its stamps, or a state outside the goal read since it began (a
noisy line can lose every frame that carried the stamps; issue #30's campaign, seed 3)."""

from __future__ import annotations

from types import SimpleNamespace

from daemon.rt.gripper_watch import GripperWatch
from daemon.rt.outcomes import GripOutcome
from daemon.rt.steps import RtGrip
from hal import EndEffector, GripperState

MS = 1_000_000


class ReadGripper(EndEffector):
    """The states a link delivered, one a tick; no stamps (every frame carrying them was lost)."""

    def __init__(self, states: list[GripperState], changed_ns: int | None = None, moved_ns: int | None = None):
        self.states = list(states)
        self.changed_ns, self.moved_ns = changed_ns, moved_ns

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read(self) -> GripperState:
        return self.states.pop(0) if len(self.states) > 1 else self.states[0]


def _run(action: str, states: list[GripperState], ticks: int, timeout_s: float = 1.0, **stamps):
    """The watch ticked every 4 ms on a queued grip that became current at t = 0."""
    events, faults = [], []
    ctrl = SimpleNamespace(
        hal=SimpleNamespace(end_effector=ReadGripper(states, **stamps)),
        settings=SimpleNamespace(gripper_timeout_s=timeout_s),
        grip=RtGrip(7, action, 0, int(timeout_s * 1e9), queued=True),
        steps=SimpleNamespace(end_ns=0, promote=lambda now_ns: None),
        fault_reason=None,
        event=lambda name, **fields: events.append((name, fields)),
        fault=lambda reason, hardware=False: faults.append(reason),
    )
    watch = GripperWatch(ctrl)
    for k in range(ticks):
        watch.watch(k * 4 * MS)
        if ctrl.grip is None:
            break
    ends = [fields for name, fields in events if name == "grip_end"]
    return ends, faults


def test_a_queued_open_seen_holding_then_open_is_done_without_its_stamps():
    ends, faults = _run("open", [GripperState.HOLDING] * 30 + [GripperState.OPEN], ticks=100)
    assert faults == [] and len(ends) == 1
    assert ends[0]["outcome"] is GripOutcome.OPEN and ends[0]["queued"] is True
    assert abs(ends[0]["reported_after_s"] - 0.120) < 1e-9  # the tick that first read it open


def test_a_queued_close_seen_open_then_holding_is_done_without_its_stamps():
    ends, faults = _run("close", [GripperState.OPEN, GripperState.CLOSING, GripperState.HOLDING], ticks=100)
    assert faults == [] and [e["outcome"] for e in ends] == [GripOutcome.HOLDING]


def test_a_queued_open_read_open_all_along_without_stamps_is_not_taken_for_done():
    """Open from the first read on, and no stamp: the state may be from before the action began
    (the controller has not run it yet); it times out, a protective stop naming it."""
    ends, faults = _run("open", [GripperState.OPEN], ticks=400, timeout_s=1.0)
    assert [e["outcome"] for e in ends] == [GripOutcome.TIMEOUT]
    assert faults == ["gripper: did not open within 1.00 s (it is open)"]


def test_a_queued_open_read_open_all_along_is_done_by_the_grippers_stamp_of_its_change():
    """Open from the first read on (the open was over before the host saw the motion before it
    end), the movement's own stamp lost (the one left is the last close's, 2 s before), and the
    gripper's stamp of its change into open 0.2 s after the grip began: done, not a timeout (the
    campaign's fault, seed 7). The same with the change stamped before the grip began: the state
    is from before it, and it times out as before."""
    ends, faults = _run("open", [GripperState.OPEN], ticks=400, changed_ns=200 * MS, moved_ns=-2000 * MS)
    assert faults == [] and [e["outcome"] for e in ends] == [GripOutcome.OPEN]
    ends, faults = _run("open", [GripperState.OPEN], ticks=400, changed_ns=-500 * MS, moved_ns=-2000 * MS)
    assert [e["outcome"] for e in ends] == [GripOutcome.TIMEOUT] and faults
