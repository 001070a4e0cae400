"""A program-mode upload, planned: a timed motion in, the lines that carry it out (pure; the
driver's worker sends them). Each segment goes into a vector of the program's bank as points
equally spaced in time along its profile (mk2spec.spline.segment_points: the fewest whose
spline, the controller's, stays within the tolerance and MOVES' bounds), DIMP'd where the
controller lacks the vector or it is too small, and run by one MOVES with its duration."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mk2spec import protocol as wire
from mk2spec.motion import Motion
from mk2spec.spline import SplineMotion, segment_points

# A vector is defined this large at least (DIMP), so that the motions after reuse it without one
# (a DIMP costs a round trip on the line; MOVES names the points it runs, 1..n).
VECTOR_POINTS = 48


def line(cmd: wire.Command) -> str:
    """A command as the driver sends it (its checksum is added on the way out)."""
    return cmd.encode(checksummed=False)[:-1].decode("ascii")


@dataclass(frozen=True)
class PointSettings:
    interval_s: float  # hal.mk2.point_interval_s: the densest spacing
    max_interval_s: float  # hal.mk2.max_point_interval_s: the sparsest
    tolerance_rad: float  # hal.mk2.point_tolerance_deg: the spline's largest error on any axis


@dataclass(frozen=True)
class SegmentUpload:
    vector: str  # e.g. "B2"
    dimp: str | None  # its DIMP, where the controller lacks the vector (or it is too small)
    setpv: tuple[str, ...]  # its points' SETPV lines, less those the controller has (point 1 preset)
    points: int  # n: MOVES runs points 1..n
    duration_ms: int
    motion: SplineMotion  # what the controller will follow

    @property
    def preset(self) -> int:
        """Points the controller has already (point 1, set while idle to where the arm rests)."""
        return self.points - len(self.setpv)

    def moves(self, stream: bool = False) -> str:
        return line(wire.moves(self.vector, 1, self.points, self.duration_ms, stream=stream))


def plan_upload(
    trajectory: Motion,
    bank: str,
    profile,
    settings: PointSettings,
    vector_points: dict[str, int],
    preset: dict[str, tuple[int, ...]],
) -> tuple[list[SegmentUpload], list[tuple[str, int]]]:
    """Every segment's lines, and the vectors the upload defines (name, size). `vector_points`:
    the vectors the controller has, and their sizes; `preset`: the vectors whose point 1 it has
    set while idle (a segment that starts there need not send it)."""
    rpc = profile.rad_per_count
    segments, defined = [], []
    for k, seg in enumerate(trajectory.segments):
        pts = segment_points(
            seg,
            rpc,
            settings.interval_s,
            tolerance_rad=settings.tolerance_rad,
            max_interval_s=settings.max_interval_s,
            velocity_max=profile.velocity_max_rad_s,
            acceleration_max=profile.acceleration_max_rad_s2,
        )
        name = f"{bank}{k + 1}"
        dimp = None
        if vector_points.get(name, 0) < len(pts):  # else the vector is there: MOVES uses 1..n
            size = max(len(pts), VECTOR_POINTS)
            dimp = line(wire.dimp(name, size))
            defined.append((name, size))
        setpv = [line(wire.setpv(name, i + 1, c)) for i, c in enumerate(pts)]
        skip = int(dimp is None and preset.get(name) == tuple(int(c) for c in pts[0]))
        # The duration rounds up to whole ms: the profile gets at most 1 ms slower, never faster.
        duration_ms = math.ceil(seg.duration_s * 1000.0 - 1e-6)
        motion = SplineMotion(pts * rpc, duration_ms / 1000.0)
        segments.append(SegmentUpload(name, dimp, tuple(setpv[skip:]), len(pts), duration_ms, motion))
    return segments, defined
