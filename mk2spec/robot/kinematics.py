"""Forward and inverse kinematics of a modified-DH serial arm (Craig 1986), vectorised.

Frame i is placed by T(i-1, i) = RotX(alpha[i-1]) TransX(a[i-1]) RotZ(theta_i) TransZ(d_i);
frame 0 is the robot base frame, which is also the scene frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mk2spec.errors import UnreachableError
from mk2spec.robot.profile import RobotProfile


def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class Kinematics:
    """Forward kinematics over arrays of configurations, shape (N, dof) in rad."""

    def __init__(self, profile: RobotProfile):
        self.profile = profile
        self.dof = profile.dof
        # Constant parts of each joint transform: RotX(alpha[i-1]) and the origin offset RotX(alpha) (a, 0, d).
        self._rx = np.stack([_rot_x(a) for a in profile.alpha_rad])  # (dof, 3, 3)
        self._offset = np.einsum(
            "ijk,ik->ij", self._rx, np.stack([profile.a_m, np.zeros(self.dof), profile.d_m], axis=1)
        )  # (dof, 3)

    def frames(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (N, dof+1, 3, 3) and origins (N, dof+1, 3) of frames 0..dof."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        n = q.shape[0]
        c, s = np.cos(q), np.sin(q)
        rz = np.zeros((n, self.dof, 3, 3))
        rz[:, :, 0, 0] = c
        rz[:, :, 0, 1] = -s
        rz[:, :, 1, 0] = s
        rz[:, :, 1, 1] = c
        rz[:, :, 2, 2] = 1.0
        local = np.matmul(self._rx[None], rz)  # (N, dof, 3, 3): R(i-1, i)
        rot = np.empty((n, self.dof + 1, 3, 3))
        pos = np.empty((n, self.dof + 1, 3))
        rot[:, 0] = np.eye(3)
        pos[:, 0] = 0.0
        for i in range(self.dof):
            pos[:, i + 1] = pos[:, i] + np.einsum("njk,k->nj", rot[:, i], self._offset[i])
            rot[:, i + 1] = np.matmul(rot[:, i], local[:, i])
        return rot, pos

    def origins(self, q_rad: np.ndarray) -> np.ndarray:
        """Frame origins (N, dof+1, 3) in m."""
        return self.frames(q_rad)[1]

    def tcp(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool centre point positions (N, 3) and approach directions (z of the last frame, (N, 3))."""
        rot, pos = self.frames(q_rad)
        last_r, last_p = rot[:, -1], pos[:, -1]
        return last_p + last_r @ self.profile.tcp_m, last_r[:, :, 2]


@dataclass(frozen=True)
class IkSolution:
    q_rad: np.ndarray
    arm: str  # "front" (shoulder towards the target) or "back" (over the top, base turned 180 deg)
    elbow: str  # "up" or "down"


# Closed-form round-off (acos near +-1 loses ~sqrt(eps)): a solution this close outside a joint
# limit is taken as on it.
_LIMIT_SLACK_RAD = 1e-7


def _wrap_candidates(angle_rad: float, lo: float, hi: float) -> list[float]:
    """All angle + 2 pi k inside [lo, hi] (within the round-off slack, then clamped)."""
    out = []
    base = math.remainder(angle_rad, 2.0 * math.pi)
    for k in (-1, 0, 1):
        v = base + 2.0 * math.pi * k
        if lo - _LIMIT_SLACK_RAD <= v <= hi + _LIMIT_SLACK_RAD:
            out.append(min(max(v, lo), hi))
    return out


class PickerIk:
    """Closed-form inverse kinematics of the MK2's kinematic class.

    The class: base yaw (joint 1), three parallel pitch joints (2-4) whose arm plane contains the
    base axis, then a roll about the gripper axis (joint 5), with the TCP on that axis. The arm
    plane therefore contains the base axis, the wrist and the approach direction: a 5-DOF arm can
    reach a position with an approach only when the approach lies in the vertical plane through the
    base axis and the target (or is vertical).
    """

    def __init__(self, kinematics: Kinematics):
        p = kinematics.profile
        expected = np.radians([0.0, -90.0, 0.0, 0.0, 90.0])
        if (
            p.dof != 5
            or not np.allclose(p.alpha_rad, expected)
            or np.any(p.d_m != 0)
            or np.any(p.tcp_m[:2] != 0)
            or p.a_m[0] != 0
        ):
            raise ValueError(f"closed-form IK supports the MK2 kinematic class only, not profile {p.name!r}")
        self.kin = kinematics
        self.profile = p
        self.a1, self.a2, self.a3, self.a4 = (float(v) for v in p.a_m[1:5])
        self.tool_m = float(p.tcp_m[2])

    def solve(self, tcp_m, approach=None, roll_rad: float = 0.0) -> list[IkSolution]:
        """Every solution within the joint limits for a TCP position and approach direction.

        `approach` is the gripper axis (unit vector, from the wrist to the TCP); default: horizontal,
        pointing away from the base. Raises UnreachableError with the reason when there is none.
        """
        p = np.asarray(tcp_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise UnreachableError(f"target: expected a finite [x, y, z] in m, got {tcp_m!r}")
        horiz = math.hypot(p[0], p[1])
        if approach is None:
            if horiz < 1e-6:
                raise UnreachableError(
                    "target is on the base axis: the default approach (horizontal, away from "
                    "the base) is undefined there; give an approach"
                )
            u = np.array([p[0] / horiz, p[1] / horiz, 0.0])
        else:
            u = np.asarray(approach, dtype=float)
            norm = float(np.linalg.norm(u))
            if u.shape != (3,) or not math.isfinite(norm) or norm < 1e-9:
                raise UnreachableError(f"approach: expected a non-zero [x, y, z], got {approach!r}")
            u = u / norm
        w = p - self.tool_m * u  # wrist centre: origin of frame 5 (eq. of the tool offset along z5)
        w_h = math.hypot(w[0], w[1])
        if w_h > 1e-9:
            yaw = math.atan2(w[1], w[0])
        elif math.hypot(u[0], u[1]) > 1e-9:
            yaw = math.atan2(u[1], u[0])
        else:
            raise UnreachableError(
                "target: the wrist centre lies on the base axis with a vertical approach "
                "(a singular pose); move the target off the axis"
            )
        normal = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        off_plane = float(u @ normal)
        if abs(off_plane) > 1e-6:
            raise UnreachableError(
                f"approach {np.round(u, 4).tolist()} leaves the arm plane by "
                f"{math.degrees(math.asin(min(1.0, abs(off_plane)))):.2f} deg: "
                "a 5-DOF arm needs the approach in the vertical plane through the base axis and the target"
            )

        lo, hi = self.profile.position_min_rad, self.profile.position_max_rad
        solutions: list[IkSolution] = []
        reasons: list[str] = []
        reach = self.a2 + self.a3
        for arm, th1 in (("front", yaw), ("back", yaw + math.pi)):
            radial = np.array([math.cos(th1), math.sin(th1), 0.0])
            r_w, z_w = float(w @ radial), float(w[2])
            # Pitch angles phi above the horizontal in the arm plane (r, z): link k points along
            # phi_k = -(theta_2 + ... + theta_k); the gripper axis z5 is at phi_4 + 90 deg.
            psi = math.atan2(float(u[2]), float(u @ radial))
            phi4 = psi - math.pi / 2.0
            r4, z4 = r_w - self.a4 * math.cos(phi4), z_w - self.a4 * math.sin(phi4)
            dr, dz = r4 - self.a1, z4
            dist = math.hypot(dr, dz)
            cos_e = (dist * dist - self.a2**2 - self.a3**2) / (2.0 * self.a2 * self.a3)
            if cos_e > 1.0 + 1e-12 or cos_e < -1.0 - 1e-12:
                reasons.append(
                    f"{arm} arm: wrist pitch axis {dist:.3f} m from the shoulder, reach is "
                    f"[{abs(self.a2 - self.a3):.3f}, {reach:.3f}] m"
                )
                continue
            cos_e = max(-1.0, min(1.0, cos_e))
            for elbow, sign in (("up", 1.0), ("down", -1.0)):
                delta = sign * math.acos(cos_e)  # phi3 - phi2
                phi2 = math.atan2(dz, dr) - math.atan2(self.a3 * math.sin(delta), self.a2 + self.a3 * math.cos(delta))
                phi3 = phi2 + delta
                raw = [th1, -phi2, -(phi3 - phi2), -(phi4 - phi3), roll_rad]
                options = [_wrap_candidates(v, lo[i], hi[i]) for i, v in enumerate(raw)]
                missing = [i for i, o in enumerate(options) if not o]
                if missing:
                    i = missing[0]
                    reasons.append(
                        f"{arm} arm, elbow {elbow}: joint {i + 1} would be "
                        f"{math.degrees(math.remainder(raw[i], 2 * math.pi)):.1f} deg, "
                        f"outside [{math.degrees(lo[i]):.1f}, {math.degrees(hi[i]):.1f}] deg"
                    )
                    continue
                for combo in np.array(np.meshgrid(*options, indexing="ij")).reshape(5, -1).T:
                    solutions.append(IkSolution(combo.copy(), arm, elbow))
            if cos_e in (1.0, -1.0) and len(solutions) >= 2:
                # Stretched or folded: both elbow branches coincide.
                if np.allclose(solutions[-1].q_rad, solutions[-2].q_rad):
                    solutions.pop()
        if not solutions:
            raise UnreachableError(f"target {np.round(p, 4).tolist()} m is unreachable: " + "; ".join(reasons))
        # Guard the closed form with the forward kinematics.
        qs = np.stack([s.q_rad for s in solutions])
        tcp, app = self.kin.tcp(qs)
        ok = (np.linalg.norm(tcp - p, axis=1) < 1e-7) & (np.linalg.norm(app - u, axis=1) < 1e-7)
        return [s for s, good in zip(solutions, ok, strict=True) if good]
