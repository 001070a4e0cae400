"""What a program-mode state frame says of the motion the host follows: the reference the
controller was to follow at the instant of the sample (so the following-error check holds for a
state a poll period old), the motion's start and arrival (the controller's own stamps, from the
frame or, for a queued motion followed late, from MSTAT), how long a queued motion waited for its
lines, whether it is over, and whether the controller has nothing left to run; and the gripper's
stamps. Reads the frame and the queue's mirror; writes only the program's stamps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.base import ProgramProgress
from hal.mk2.clock import ControllerClock
from hal.mk2.clock import stamp_s as frame_stamp_s
from hal.mk2.queue_mirror import Program, QueueMirror
from mk2spec import protocol as wire
from mk2spec.spline import SplineMotion


@dataclass(frozen=True)
class Frame:
    """One state frame on the host's clocks."""

    ps: wire.ProgramState
    received_s: float  # host monotonic s
    clock_s: float  # the controller's clock, unwrapped
    full: int  # the item it reports on, numbered since the last CLRBUF

    def stamp_s(self, stamp_ms: int) -> float:
        return frame_stamp_s(self.clock_s, self.ps.clock_ms, stamp_ms)


@dataclass(frozen=True)
class Followed:
    reference_rad: np.ndarray | None
    progress: ProgramProgress
    idle: bool  # the controller has nothing left to run


class ProgramFollower:
    def __init__(self, mirror: QueueMirror, clock: ControllerClock):
        self._mirror = mirror
        self._clock = clock

    def follow(self, program: Program, f: Frame, abort_answered_s: float) -> Followed:
        ps, mirror = f.ps, self._mirror
        live = self._live(program, f)
        n = len(program.motions)
        local = None if program.first_index is None else f.full - program.first_index
        started_s, ref = None, None
        if live and local is not None and 0 <= local < n and ps.started_ms != wire.NO_TIME:
            started_s = f.stamp_s(ps.started_ms)
            if not program.aborted:
                ref = program.motions[local].sample(f.clock_s - started_s)[0]
            self._stamps_running(program, f, local, started_s)
        elif live and local is not None and local >= n and not program.aborted:
            # The controller is past it (a queued item runs): its stamps come by MSTAT, and the
            # reference is that of the item running now.
            self._stamps_passed(program, f)
            ref = self._queued_reference(program, f)
        if program.waited_s is None and program.after_id is not None and live and local is not None and local >= 0:
            self._note_wait(program, f, local)
        finished = live and self._finished(program, f, started_s, local, abort_answered_s)
        # Nothing left to run: the last item sent (a queued open, maybe) is over too. Not before:
        # a CLRBUF then would renumber the queue under a gripper action still running.
        idle = (
            finished
            and not mirror.chain
            and not (ps.status & wire.ST_MOVING)
            and (mirror.last_id is None or f.full >= mirror.last_id)
            and ps.arrived_ms != wire.NO_TIME
        )
        progress = ProgramProgress(
            min(max(local, 0), n - 1) if live and local is not None and n else 0,
            program.started_ns,
            program.arrived_ns if finished else None,
            finished,
            program.live_after_s is None and not live,
            program.waited_s,
        )
        return Followed(ref, progress, idle)

    def _live(self, program: Program, f: Frame) -> bool:
        """Whether the frame answers the program: sent after its MOVES was answered, or (ids) it
        reports an item of the program or one after it, started: what runs is known by its id,
        whenever the MOVES' answer came (one lost and sent again came after the motion started,
        and the host held the arm's reference at the start: a following error of 4 deg)."""
        if program.live_after_s is not None and f.received_s > program.live_after_s:
            return True
        return (
            self._mirror.ids
            and program.first_index is not None
            and f.full >= program.first_index
            and f.ps.started_ms != wire.NO_TIME
            and f.received_s > self._mirror.cleared_t
        )

    def _stamps_running(self, program: Program, f: Frame, local: int, started_s: float) -> None:
        """The frame reports on one of the program's own segments."""
        to_ns, n = self._clock.to_ns, len(program.motions)
        if local == 0 and program.started_ns is None:
            program.started_ns = to_ns(started_s)
        elif program.started_ns is None:  # followed late (queued): its first segment's MSTAT
            first = self._mirror.stamps.get(program.first_index)
            if first is not None and first[0] != wire.NO_TIME:
                program.started_ns = to_ns(f.stamp_s(first[0]))
        if local == n - 1 and f.ps.arrived_ms != wire.NO_TIME and not program.aborted:
            program.arrived_ns = to_ns(f.stamp_s(f.ps.arrived_ms))

    def _stamps_passed(self, program: Program, f: Frame) -> None:
        to_ns, stamps, n = self._clock.to_ns, self._mirror.stamps, len(program.motions)
        first, last = stamps.get(program.first_index), stamps.get(program.first_index + n - 1)
        if program.started_ns is None and first is not None and first[0] != wire.NO_TIME:
            program.started_ns = to_ns(f.stamp_s(first[0]))
        if last is not None and last[1] != wire.NO_TIME:
            program.arrived_ns = to_ns(f.stamp_s(last[1]))

    def _note_wait(self, program: Program, f: Frame, local: int) -> None:
        """Queued: how long the controller held the motion's start for its lines."""
        stamps = self._mirror.stamps
        before, mine = stamps.get(program.after_id), stamps.get(program.first_index)
        start_ms = mine[0] if mine is not None else f.ps.started_ms if local == 0 else wire.NO_TIME
        if before is not None and before[2] != wire.NO_TIME and start_ms != wire.NO_TIME:
            program.waited_s = max(0.0, ((start_ms - before[2]) % wire.MS_WRAP) / 1000.0)

    def _finished(
        self, program: Program, f: Frame, started_s: float | None, local: int | None, abort_answered_s: float
    ) -> bool:
        """Whether the controller is done with the program (at the goal, or stopped); `local`: the
        motion the frame reports on, numbered in the program (past its end: a queued item runs)."""
        ps = f.ps
        if ps.status & wire.ST_FAULT:  # its protective stop stays latched until the reset
            return not ps.status & wire.ST_MOVING
        at_rest = not ps.status & (wire.ST_MOVING | wire.ST_PROTECTIVE_STOP)
        if program.aborted:
            return at_rest and f.received_s > abort_answered_s
        last = len(program.motions) - 1
        # Over only with its start known (a queued program followed late, past its first segment:
        # from MSTAT) and, queued, the controller's wait before it.
        if program.started_ns is None or (program.after_id is not None and program.waited_s is None):
            return False
        if local is not None and local > last:  # the controller went on: over once its arrival is in
            return program.arrived_ns is not None
        # The arrival stamp too: a poll can catch the in-position bit a controller step before the
        # motion's own arrival stamp (two readings of one instant); without it the motion would end
        # with no measured time. The next poll has both.
        return (
            local == last
            and started_s is not None
            and f.clock_s - started_s >= program.motions[last].duration_s
            and bool(ps.status & wire.ST_IN_POSITION)
            and ps.arrived_ms != wire.NO_TIME
            and at_rest
        )

    def _queued_reference(self, program: Program, f: Frame) -> np.ndarray | None:
        """The reference of the queued item the controller is on: a motion of the chain, at the
        frame's instant; a gripper action or a motion not yet started, the end of the last motion
        queued before it (the arm holds there), whatever the host still follows (an earlier
        motion whose end it has not read yet: docs/reliability.md). None only where no motion
        before it is known."""
        before: tuple[int, SplineMotion] | None = None  # the last motion queued before the item
        for prog in (program, *self._mirror.chain.values()):
            if prog.first_index is None:
                continue
            local = f.full - prog.first_index
            if 0 <= local < len(prog.motions) and f.ps.started_ms != wire.NO_TIME:
                return prog.motions[local].sample(f.clock_s - f.stamp_s(f.ps.started_ms))[0]
            last = min(local, len(prog.motions)) - 1
            if last >= 0 and (before is None or prog.first_index + last > before[0]):
                before = (prog.first_index + last, prog.motions[last])
        if before is None:
            return None
        motion = before[1]
        return motion.sample(motion.duration_s)[0]

    def gripper_stamps(self, ee, f: Frame) -> None:
        """The gripper's own stamps, for its measured times; a queued action's start from its
        MSTAT where the polls missed the movement."""
        ps, to_ns, mirror = f.ps, self._clock.to_ns, self._mirror
        if ps.gripper_ms != wire.NO_TIME:
            ee.changed_ns = to_ns(f.stamp_s(ps.gripper_ms))
            if ps.gripper in (1, 4):  # closing, opening: the movement began then
                ee.moved_ns = ee.changed_ns
        if not mirror.qgrips:
            return
        for grip in mirror.qgrips:
            st = mirror.stamps.get(grip.index) if grip.index is not None else None
            if grip.index == f.full:  # the one running or last started: this poll's own stamps
                st = (ps.started_ms,)
            if st is not None and st[0] != wire.NO_TIME:
                began = to_ns(f.stamp_s(st[0]))
                ee.moved_ns = began if ee.moved_ns is None else max(ee.moved_ns, began)
        mirror.qgrips = [g for g in mirror.qgrips if g.index is None or g.index >= mirror.passed - 2]
