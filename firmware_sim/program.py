"""Program mode in the controller: position vectors, a queue of motions, and their interpolation.

The paper (section 3): the MK2 "can be programmed by specifying a sequence of points in the
configuration space and by specifying how long the motion along these points should take. The
robot controller interpolates between these points ... and assumes that the velocity at the
initial and final point should be zero. Furthermore, the robot controller is able to execute
several of these motions, one after the other."

A motion is points and a duration, interpolated as mk2spec/spline.py says (the contract both
sides share).

The queue runs motions one after the other; after each, the controller holds the last point until
the arm is in position (the ~0.2 s settle the paper measured), then starts the next. Each motion
is timestamped with the controller's clock: started, arrived (first within the arrival band of
its end point, and staying there), in position.

Gripper actions queue beside the motions (`QGRIP CLOSE`, `QGRIP OPEN`): one starts when the
motion before it is in position, the arm holds meanwhile, and the next item starts once the
fingers are done. A close that ends empty (nothing grasped) halts the queue: everything after it
is dropped, the arm holds where it is, and MOVES and QGRIP are refused until CLRBUF, as a robot
program that checks its grasp before it pulls. So a host can queue a whole pick ahead (approach,
close, retreat, drop, open) and the controller runs it without waiting for the line between its
steps.

Each item has the controller's own number (from 0 after CLRBUF) and, on numbered lines, the
host's id for it (`MOVES ... ID kk`, `QGRIP ... ID kk`): the P frame and MSTAT name an item by
the host's id where it gave one, and MSTAT tells its state (queued, running, done, aborted, or no
such item: item_state), so a host that lost an answer asks instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mk2spec.spline import SplineMotion


def item_wire_id(item) -> int:
    """What the wire calls a queued item (P frame, MSTAT): the host's id, else its own number."""
    return item.item_id if item.item_id is not None else item.index % 256


def item_state(item) -> str:
    """An item's state letter in an MSTAT reply (mk2spec.protocol.ITEM_STATES); None: no such item."""
    if item is None:
        return "U"
    if item.aborted:
        return "A"
    if item.in_position_s is not None:
        return "D"
    return "Q" if item.started_s is None else "R"


@dataclass
class Motion:
    """One queued motion (the shared SplineMotion) and the controller's timestamps."""

    index: int  # numbered from 0 after CLRBUF (mod 256 on the wire)
    spline: SplineMotion
    item_id: int | None = None  # the host's id for it (numbered lines: MOVES ... ID kk), mod 256
    started_s: float | None = None
    arrived_s: float | None = None  # from the reference's end on, within the arrival band, and stayed
    in_position_s: float | None = None
    aborted: bool = False
    # A stop on the motion's own path (A while it runs): its time slows from rate 1 to 0 as fast
    # as every axis's acceleration bound allows, so the arm stops on the interpolated path (a
    # straight line for the paper's segments, the blended curve for a smooth motion).
    stop: list | None = None  # [last t, tau, rate], and the bounds
    stop_amax: np.ndarray | None = None
    ran_out: bool = False  # the stop reached the end of a streamed motion's points before rest

    @property
    def finished(self) -> bool:
        return self.in_position_s is not None or self.aborted

    @property
    def wire_id(self) -> int:
        return item_wire_id(self)

    @property
    def duration_s(self) -> float:
        return self.spline.duration_s

    @property
    def end_rad(self) -> np.ndarray:
        return self.spline.end_rad

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.stop is not None:
            return self._stopping(t_s)
        return self.spline.sample(t_s - self.started_s)

    def _stopping(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        last, tau, rate = self.stop
        dt = t_s - last
        p, v, a = self.spline.sample(tau)
        dec = 0.0
        if rate > 0:  # the greatest rate^ (< 0) with |a rate^2 + v rate^| <= 97% of every bound
            lo, hi = -np.inf, np.inf
            for j, amax in enumerate(0.97 * self.stop_amax):
                c = a[j] * rate * rate
                if abs(v[j]) > 1e-12:
                    u1, u2 = (-amax - c) / v[j], (amax - c) / v[j]
                    lo, hi = max(lo, min(u1, u2)), min(hi, max(u1, u2))
            dec = min(lo, 0.0) if lo <= hi else min(hi, 0.0)
            if dt > 0:
                new_rate = max(rate + dec * dt, 0.0)
                new_tau = min(tau + 0.5 * (rate + new_rate) * dt, self.duration_s)
                if not self.spline.complete and new_tau >= self.spline.defined_until_s:  # streamed: not here yet
                    self.ran_out = True
                    return p, v * rate, a * rate * rate + v * dec
                tau, rate = new_tau, new_rate
                p, v, a = self.spline.sample(tau)
        self.stop = [t_s, tau, rate]
        if rate <= 0.0:
            self.aborted, self.arrived_s = True, None
            self.stopped_rad = p
            zero = np.zeros_like(p)
            return p, zero, zero
        return p, v * rate, a * rate * rate + v * dec

    def stop_on_path(self, t_s: float, amax: np.ndarray) -> None:
        if self.started_s is not None and self.stop is None and not self.finished:
            self.stop, self.stop_amax = [t_s, t_s - self.started_s, 1.0], np.asarray(amax, dtype=float)


@dataclass
class GripAction:
    """A queued gripper action: it starts when the item before it is done, the arm holds
    `end_rad` meanwhile; done (arrived and in position at once) when the fingers are."""

    index: int
    close: bool
    end_rad: np.ndarray  # where the arm is held meanwhile: the end of the item before it
    item_id: int | None = None  # the host's id for it (QGRIP ... ID kk), mod 256
    started_s: float | None = None
    arrived_s: float | None = None  # the fingers done: closed (holding or empty) or open
    in_position_s: float | None = None
    aborted: bool = False
    outcome: str | None = None  # the gripper's state when done
    stop = None  # never stopped on a path: the arm does not move
    duration_s = 0.0  # an A while it runs drops it (the fingers finish on their own)

    @property
    def finished(self) -> bool:
        return self.in_position_s is not None or self.aborted

    @property
    def wire_id(self) -> int:
        return item_wire_id(self)

    def reference(self, t_s: float):
        zero = np.zeros_like(self.end_rad)
        return self.end_rad, zero, zero


class MotionQueue:
    """Motions (and gripper actions) run one after the other; after each motion the end point is
    held until in position."""

    def __init__(self, gripper=None):
        self.gripper = gripper  # mk2spec.gripper.GripperModel: what a queued gripper action moves
        self.motions: list[Motion | GripAction] = []  # everything since CLRBUF, in order
        self.next_index = 0
        self.hold_rad: np.ndarray | None = None  # the reference when no motion runs
        # A queued close ended empty: the queue takes nothing more until CLRBUF (a host that queued
        # ahead learns of the miss a poll late; what it sends meanwhile must not run either).
        self.halted = False
        self.late: Motion | None = None  # a streamed motion that reached a point it does not hold
        self.ran_out = False  # a stop on a streamed motion's path reached the end of its points

    def clear(self) -> None:
        """CLRBUF: forget motions not started (a running one finishes)."""
        running = self.current
        self.halted = False
        self.motions = [running] if running is not None else []
        self.next_index = (running.index + 1) if running is not None else 0

    def append(
        self,
        points_rad: np.ndarray,
        duration_s: float,
        spline: SplineMotion | None = None,
        item_id: int | None = None,
    ) -> Motion:
        """MOVES: a motion after everything queued (`spline`: a StreamedSplineMotion, whose points
        come while it runs; `item_id`: the host's id for it)."""
        m = Motion(self.next_index, spline if spline is not None else SplineMotion(points_rad, duration_s), item_id)
        self.next_index += 1
        self.motions.append(m)
        return m

    def append_grip(self, close: bool, item_id: int | None = None) -> GripAction:
        """QGRIP: a gripper action after everything queued (the arm held at the queue's end)."""
        g = GripAction(self.next_index, close, np.array(self.end_of_queue_rad, dtype=float), item_id)
        self.next_index += 1
        self.motions.append(g)
        return g

    def item(self, index_mod_256: int) -> Motion | GripAction | None:
        """The latest item numbered so on the wire (the host's id where it gave one, else the
        controller's own number; both mod 256)."""
        for m in reversed(self.motions):
            if m.wire_id == index_mod_256:
                return m
        return None

    @property
    def current(self) -> Motion | None:
        """The motion running or settling, else None."""
        for m in self.motions:
            if not m.finished:
                return m if m.started_s is not None else None
        return None

    @property
    def last(self) -> Motion | None:
        """The motion the state reports on: the one running, else the last one started."""
        started = [m for m in self.motions if m.started_s is not None]
        return started[-1] if started else None

    @property
    def pending(self) -> bool:
        return any(not m.finished for m in self.motions)

    @property
    def end_of_queue_rad(self) -> np.ndarray | None:
        return self.motions[-1].end_rad if self.motions else self.hold_rad

    def stop_on_path(self, t_s: float, amax: np.ndarray) -> bool:
        """A: the running motion stops on its path (Motion.stop_on_path), the rest is dropped;
        False when none runs (then nothing moves: drop the queue). A streamed motion stops on the
        path its points define; if that ends before the arm is at rest, `ran_out` is set and the
        controller's synchronised stop takes over there."""
        running = self.current
        for m in self.motions:
            if not m.finished and m is not running:
                m.aborted, m.arrived_s = True, None
        if running is None or t_s - running.started_s >= running.duration_s:
            self.abort()
            return False
        running.stop_on_path(t_s, amax)
        return True

    def abort(self) -> None:
        """Drop every unfinished motion (the model's protective stop brings the arm to rest)."""
        for m in self.motions:
            if not m.finished:
                m.aborted, m.arrived_s = True, None
        self.hold_rad = None

    def reference(
        self, t_s: float, counts_rad: np.ndarray, in_position: bool, band_rad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The reference at controller time t, given the arm's encoder position and in-position
        flag (which end a settle); None when nothing was ever programmed."""
        for m in self.motions:
            if m.stop is not None:  # stopping on its path, until at rest there
                ref = m.reference(t_s)
                if m.ran_out:
                    self.ran_out = True
                    return None
                if m.aborted:
                    self.hold_rad = m.stopped_rad
                return ref
            if m.finished:
                continue
            if m.started_s is None:
                m.started_s = t_s
                if isinstance(m, GripAction):
                    self.gripper.command(m.close, t_s)
            if isinstance(m, GripAction):
                if not self._grip_done(m, t_s):
                    return m.reference(t_s)
                continue
            if t_s - m.started_s < m.duration_s:
                if t_s - m.started_s >= m.spline.defined_until_s:
                    self.late = m  # streamed, and its next point is not here: the controller stops
                    return None
                return m.reference(t_s)
            # Arrival: from the end of the reference on, the first instant after which the arm
            # stays within the band of the end point (the daemon's end of a motion, at 1 kHz).
            near = bool(np.all(np.abs(counts_rad - m.end_rad) <= band_rad))
            m.arrived_s = (t_s if m.arrived_s is None else m.arrived_s) if near else None
            if in_position:  # the settle is over: the next motion starts now
                m.in_position_s = t_s
                m.arrived_s = t_s if m.arrived_s is None else m.arrived_s
                self.hold_rad = m.end_rad
                continue
            zero = np.zeros_like(m.end_rad)
            return m.end_rad, zero, zero
        if self.hold_rad is None:
            return None
        zero = np.zeros_like(self.hold_rad)
        return self.hold_rad, zero, zero

    def _grip_done(self, g: GripAction, t_s: float) -> bool:
        """Whether the queued gripper action is over; a close that ends empty halts the queue (the
        rest dropped: nothing was grasped), a gripper fault drops it all."""
        self.gripper.advance_to(t_s)  # at the controller's step, not its next I/O
        state = self.gripper.state
        done = state in ("holding", "empty") if g.close else state == "open"
        if state == "fault":
            self.abort()
            return True
        if not done:
            return False
        g.outcome = state
        g.arrived_s = g.in_position_s = max(self.gripper.changed_s or t_s, g.started_s)
        self.hold_rad = g.end_rad
        if g.close and state == "empty":
            self.halted = True
            for m in self.motions[self.motions.index(g) + 1 :]:
                if not m.finished:
                    m.aborted, m.arrived_s = True, None
        return True
