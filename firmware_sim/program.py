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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mk2spec.spline import SplineMotion


@dataclass
class Motion:
    """One queued motion (the shared SplineMotion) and the controller's timestamps."""

    index: int  # numbered from 0 after CLRBUF (mod 256 on the wire)
    spline: SplineMotion
    started_s: float | None = None
    arrived_s: float | None = None  # from the reference's end on, within the arrival band, and stayed
    in_position_s: float | None = None
    aborted: bool = False

    @property
    def finished(self) -> bool:
        return self.in_position_s is not None or self.aborted

    @property
    def duration_s(self) -> float:
        return self.spline.duration_s

    @property
    def end_rad(self) -> np.ndarray:
        return self.spline.end_rad

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.spline.sample(t_s - self.started_s)


class MotionQueue:
    """Motions run one after the other; after each the end point is held until in position."""

    def __init__(self):
        self.motions: list[Motion] = []  # everything since CLRBUF, in order
        self.next_index = 0
        self.hold_rad: np.ndarray | None = None  # the reference when no motion runs

    def clear(self) -> None:
        """CLRBUF: forget motions not started (a running one finishes)."""
        running = self.current
        self.motions = [running] if running is not None else []
        self.next_index = (running.index + 1) if running is not None else 0

    def append(self, points_rad: np.ndarray, duration_s: float) -> Motion:
        m = Motion(self.next_index, SplineMotion(points_rad, duration_s))
        self.next_index += 1
        self.motions.append(m)
        return m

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
            if m.finished:
                continue
            if m.started_s is None:
                m.started_s = t_s
            if t_s - m.started_s < m.duration_s:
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
