"""Robot profile: kinematics, limits, drives and collision capsules, loaded from TOML.

A profile is plain data (frozen dataclasses and read-only numpy arrays). Angles are stored
in radians inside the program (`_rad`, `_rad_s`, `_rad_s2`) and written in degrees in the
files (`_deg`, `_deg_s`, `_deg_s2`), as in the paper's Tables 1 and 2.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mk2spec.errors import InputError
from mk2spec.tomlfile import load_toml


def _frozen(values: Any, dtype=float) -> np.ndarray:
    arr = np.array(values, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Capsule:
    """A capsule (segment swept by a ball) rigidly attached to one frame of the chain.

    `from_m` and `to_m` are the segment's ends in that frame's coordinates.
    """

    name: str
    frame: int
    radius_m: float
    from_m: np.ndarray
    to_m: np.ndarray

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.to_m - self.from_m))


@dataclass(frozen=True)
class RobotProfile:
    name: str
    # Modified DH (Craig 1986): T(i-1,i) = RotX(alpha[i-1]) TransX(a[i-1]) RotZ(theta_i) TransZ(d_i)
    alpha_rad: np.ndarray
    a_m: np.ndarray
    d_m: np.ndarray
    tcp_m: np.ndarray
    position_min_rad: np.ndarray
    position_max_rad: np.ndarray
    velocity_max_rad_s: np.ndarray
    acceleration_max_rad_s2: np.ndarray
    gear_ratio: np.ndarray
    encoder_counts_per_motor_rev: int
    encoder_quadrature: int
    settle_time_s: float
    following_error_max_rad: np.ndarray
    home_rad: np.ndarray
    capsules: tuple[Capsule, ...]
    # Peak link-side torque per joint, N m, for the tools that need one (URDF's efforts); the
    # planner does not use it (its bound is the acceleration, eq. 3). None: not given.
    effort_max_nm: np.ndarray | None = None
    # The drive's arrival (docs/motion-core.md, "The final settle"): over the last
    # `arrival_time_s` of a motion no joint brakes harder than this, so that the drive's
    # tracking lag at the end of the setpoints is inside the arrival band. None: no such limit
    # (the paper's timing to the end).
    arrival_acceleration_max_rad_s2: np.ndarray | None = None
    arrival_time_s: float = 0.0

    @property
    def arrival(self) -> tuple[np.ndarray, float] | None:
        """(per-joint acceleration bound, seconds) of the motion's end, or None without one."""
        if self.arrival_acceleration_max_rad_s2 is None or self.arrival_time_s <= 0:
            return None
        return self.arrival_acceleration_max_rad_s2, self.arrival_time_s

    @property
    def dof(self) -> int:
        return int(self.alpha_rad.shape[0])

    @property
    def counts_per_link_rev(self) -> np.ndarray:
        """Encoder resolution on the link side: counts x quadrature x gear ratio."""
        return self.encoder_counts_per_motor_rev * self.encoder_quadrature * self.gear_ratio

    @property
    def rad_per_count(self) -> np.ndarray:
        return 2.0 * math.pi / self.counts_per_link_rev

    def limit_violations(self, q_rad: np.ndarray, field: str = "q", slack_rad: float = 1e-12) -> list[str]:
        """Human-readable joint-limit violations of one configuration (empty when within)."""
        q_rad = np.asarray(q_rad, dtype=float)
        out = []
        for i in range(self.dof):
            lo, hi = self.position_min_rad[i], self.position_max_rad[i]
            if not (lo - slack_rad <= q_rad[i] <= hi + slack_rad):
                out.append(
                    f"{field} joint {i + 1} = {math.degrees(q_rad[i]):.3f} deg is outside "
                    f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"
                )
        return out

    def within_limits(self, q_rad: np.ndarray) -> np.ndarray:
        """Vectorised limit test for configurations of shape (..., dof)."""
        q_rad = np.asarray(q_rad, dtype=float)
        return np.all((q_rad >= self.position_min_rad - 1e-12) & (q_rad <= self.position_max_rad + 1e-12), axis=-1)


_TOP_KEYS = {"name", "kinematics", "limits", "drive", "poses", "capsule"}
_SECTION_KEYS = {
    "kinematics": {"alpha_deg", "a_m", "d_m", "tcp_m"},
    "limits": {
        "position_min_deg",
        "position_max_deg",
        "velocity_max_deg_s",
        "acceleration_max_deg_s2",
        "effort_max_nm",
    },
    "drive": {
        "gear_ratio",
        "encoder_counts_per_motor_rev",
        "encoder_quadrature",
        "settle_time_s",
        "following_error_max_deg",
        "arrival_acceleration_max_deg_s2",
        "arrival_time_s",
    },
    "poses": {"home_deg"},
}
_CAPSULE_KEYS = {"name", "frame", "radius_m", "from", "to"}


def _vector(section: dict, key: str, where: str, n: int | None) -> np.ndarray:
    if key not in section:
        raise InputError(f"{where}: missing key '{key}'")
    value = section[key]
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise InputError(f"{where}.{key}: expected a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise InputError(f"{where}.{key}: expected {n} values (one per joint), got {len(value)}")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}.{key}: values must be finite, got {value!r}")
    return arr


def _check_keys(section: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(section) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")


def _origin_in_frame(alpha_rad: np.ndarray, a_m: np.ndarray, d_m: np.ndarray, frame: int, n: int) -> np.ndarray:
    """Origin of frame n expressed in frame `frame` (n == frame or frame + 1; fixed for d along z)."""
    if n == frame:
        return np.zeros(3)
    # T(frame, frame+1) = RotX(alpha) TransX(a) RotZ(theta) TransZ(d): origin at RotX(alpha) (a, 0, d).
    al = alpha_rad[frame]
    return np.array([a_m[frame], -math.sin(al) * d_m[frame], math.cos(al) * d_m[frame]])


def _capsule_end(value: Any, frame: int, dof: int, alpha, a, d, tcp, where: str) -> np.ndarray:
    if isinstance(value, str):
        token = value.strip().lower()
        if token == "tcp":
            if frame != dof:
                raise InputError(f"{where}: 'tcp' is only rigid in frame {dof}, not in frame {frame}")
            return np.array(tcp, dtype=float)
        parts = token.split()
        if len(parts) == 2 and parts[0] == "origin" and parts[1].isdigit():
            n = int(parts[1])
            if n not in (frame, frame + 1) or n > dof:
                raise InputError(
                    f"{where}: 'origin {n}' is not rigid in frame {frame} (use origin {frame} or {frame + 1})"
                )
            if n == frame:
                return np.zeros(3)
            return _origin_in_frame(alpha, a, d, frame, n)
        raise InputError(f"{where}: expected [x, y, z] in m, 'origin N' or 'tcp', got {value!r}")
    if isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) for v in value):
        return np.array(value, dtype=float)
    raise InputError(f"{where}: expected [x, y, z] in m, 'origin N' or 'tcp', got {value!r}")


def parse_profile(data: dict, source: str = "profile") -> RobotProfile:
    """Build a RobotProfile from the parsed TOML mapping; every error names its field."""
    _check_keys(data, _TOP_KEYS, source)
    for section, keys in _SECTION_KEYS.items():
        if section not in data:
            raise InputError(f"{source}: missing section [{section}]")
        _check_keys(data[section], keys, f"{source}.{section}")
    kin, lim, drv, poses = data["kinematics"], data["limits"], data["drive"], data["poses"]
    alpha = np.radians(_vector(kin, "alpha_deg", f"{source}.kinematics", None))
    n = alpha.shape[0]
    if n < 1:
        raise InputError(f"{source}.kinematics.alpha_deg: at least one joint is needed")
    a = _vector(kin, "a_m", f"{source}.kinematics", n)
    d = _vector(kin, "d_m", f"{source}.kinematics", n)
    tcp = _vector(kin, "tcp_m", f"{source}.kinematics", 3)
    qmin = np.radians(_vector(lim, "position_min_deg", f"{source}.limits", n))
    qmax = np.radians(_vector(lim, "position_max_deg", f"{source}.limits", n))
    bad = np.nonzero(qmin >= qmax)[0]
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{source}.limits: joint {i + 1} position_min_deg {math.degrees(qmin[i])} must be below "
            f"position_max_deg {math.degrees(qmax[i])}"
        )
    vmax = np.radians(_vector(lim, "velocity_max_deg_s", f"{source}.limits", n))
    amax = np.radians(_vector(lim, "acceleration_max_deg_s2", f"{source}.limits", n))
    for key, arr in (("velocity_max_deg_s", vmax), ("acceleration_max_deg_s2", amax)):
        if np.any(arr <= 0):
            raise InputError(f"{source}.limits.{key}: every value must be > 0, got {np.degrees(arr).tolist()}")
    effort = None
    if "effort_max_nm" in lim:
        effort = _vector(lim, "effort_max_nm", f"{source}.limits", n)
        if np.any(effort <= 0):
            raise InputError(f"{source}.limits.effort_max_nm: every value must be > 0 N m, got {effort.tolist()}")
    gear = _vector(drv, "gear_ratio", f"{source}.drive", n)
    if np.any(gear <= 0):
        raise InputError(f"{source}.drive.gear_ratio: every value must be > 0, got {gear.tolist()}")
    counts = drv.get("encoder_counts_per_motor_rev", 1000)
    quad = drv.get("encoder_quadrature", 4)
    for key, val in (("encoder_counts_per_motor_rev", counts), ("encoder_quadrature", quad)):
        if not isinstance(val, int) or isinstance(val, bool) or val <= 0:
            raise InputError(f"{source}.drive.{key}: expected a positive integer, got {val!r}")
    settle = drv.get("settle_time_s", 0.2)
    if not isinstance(settle, (int, float)) or settle < 0:
        raise InputError(f"{source}.drive.settle_time_s: expected a number >= 0 s, got {settle!r}")
    ferr = np.radians(_vector(drv, "following_error_max_deg", f"{source}.drive", n))
    arrival_acc, arrival_s = _arrival(drv, amax, f"{source}.drive", n)
    home = np.radians(_vector(poses, "home_deg", f"{source}.poses", n))
    if np.any(home < qmin) or np.any(home > qmax):
        raise InputError(f"{source}.poses.home_deg: {np.degrees(home).tolist()} is outside the joint limits")

    raw_caps = data.get("capsule", [])
    if not isinstance(raw_caps, list) or not raw_caps:
        raise InputError(f"{source}: at least one [[capsule]] is needed for collision checking")
    capsules = []
    for idx, cap in enumerate(raw_caps):
        where = f"{source}.capsule[{idx}]"
        if not isinstance(cap, dict):
            raise InputError(f"{where}: expected a table")
        _check_keys(cap, _CAPSULE_KEYS, where)
        for key in _CAPSULE_KEYS:
            if key not in cap:
                raise InputError(f"{where}: missing key '{key}'")
        name = cap["name"]
        frame = cap["frame"]
        if not isinstance(frame, int) or not 0 <= frame <= n:
            raise InputError(f"{where} ({name}).frame: expected an integer in [0, {n}], got {frame!r}")
        radius = cap["radius_m"]
        if not isinstance(radius, (int, float)) or radius <= 0:
            raise InputError(f"{where} ({name}).radius_m: expected a number > 0 m, got {radius!r}")
        p0 = _capsule_end(cap["from"], frame, n, alpha, a, d, tcp, f"{where} ({name}).from")
        p1 = _capsule_end(cap["to"], frame, n, alpha, a, d, tcp, f"{where} ({name}).to")
        capsules.append(Capsule(str(name), frame, float(radius), _frozen(p0), _frozen(p1)))

    return RobotProfile(
        name=str(data.get("name", source)),
        alpha_rad=_frozen(alpha),
        a_m=_frozen(a),
        d_m=_frozen(d),
        tcp_m=_frozen(tcp),
        position_min_rad=_frozen(qmin),
        position_max_rad=_frozen(qmax),
        velocity_max_rad_s=_frozen(vmax),
        acceleration_max_rad_s2=_frozen(amax),
        gear_ratio=_frozen(gear),
        encoder_counts_per_motor_rev=counts,
        encoder_quadrature=quad,
        settle_time_s=float(settle),
        following_error_max_rad=_frozen(ferr),
        home_rad=_frozen(home),
        capsules=tuple(capsules),
        effort_max_nm=None if effort is None else _frozen(effort),
        arrival_acceleration_max_rad_s2=arrival_acc,
        arrival_time_s=arrival_s,
    )


def _arrival(drv: dict, amax_rad_s2: np.ndarray, where: str, n: int) -> tuple[np.ndarray | None, float]:
    """`[drive] arrival_acceleration_max_deg_s2` (0 < value <= the joint's acceleration bound)
    and `arrival_time_s` (0..1 s): both or neither."""
    has_acc, has_time = "arrival_acceleration_max_deg_s2" in drv, "arrival_time_s" in drv
    if has_acc != has_time:
        missing = "arrival_time_s" if has_acc else "arrival_acceleration_max_deg_s2"
        raise InputError(f"{where}.{missing}: needed with the other arrival key (both or neither)")
    if not has_acc:
        return None, 0.0
    seconds = drv["arrival_time_s"]
    if not isinstance(seconds, (int, float)) or isinstance(seconds, bool) or not 0 <= seconds <= 1:
        raise InputError(f"{where}.arrival_time_s: expected a number in [0, 1] s, got {seconds!r}")
    acc = np.radians(_vector(drv, "arrival_acceleration_max_deg_s2", where, n))
    for i in range(n):
        if not 0 < acc[i] <= amax_rad_s2[i] * (1 + 1e-9):
            raise InputError(
                f"{where}.arrival_acceleration_max_deg_s2: joint {i + 1} = {math.degrees(acc[i]):g} deg/s^2 "
                f"is outside (0, {math.degrees(amax_rad_s2[i]):g}] (its acceleration_max_deg_s2)"
            )
    return _frozen(np.minimum(acc, amax_rad_s2)), float(seconds)


def load_profile(path: str | Path) -> RobotProfile:
    return parse_profile(load_toml(path, "robot profile"), source=str(path))


_DEFAULT: RobotProfile | None = None


def default_profile() -> RobotProfile:
    """The shipped Eshed Robotec MK2 profile (parsed once)."""
    global _DEFAULT
    if _DEFAULT is None:
        text = resources.files("mk2spec.robot").joinpath("mk2.toml").read_text()
        _DEFAULT = parse_profile(tomllib.loads(text), source="mk2.toml")
    return _DEFAULT
