"""The collision world: the scene's obstacles and the robot's capsules as python-fcl objects.

A configuration is valid when it is within the joint limits and every robot-obstacle and
non-neighbour robot-robot distance is at least the safety margin. The fcl objects are built
once per scene and only their transforms change per query (the hot path of planning).

Each distance the world computes is a *constraint* c with a row rho[c] of displacement radii
(see `mk2spec.robot.bounds`): along any joint motion dq, distance c shrinks by at most
rho[c] . |dq|. The motion validator uses these rows to prove straight lines free.

For the pick cycle the world can hold fruits as sphere obstacles (the ones not being picked) and
a fruit attached to the gripper (MoveIt's attached collision object): a ball at the TCP that is
one more robot capsule, on the last frame, checked against every obstacle and the arm's links.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import fcl
import numpy as np

from daemon.core.occupancy import OccupancyField, octree_data
from daemon.core.scene import Box, Extrusion, Fruit, Prism, Scene
from daemon.core.swept import swept_faces
from mk2spec.errors import InputError, InvalidConfigurationError
from mk2spec.robot.bounds import displacement_radii
from mk2spec.robot.kinematics import Kinematics
from mk2spec.robot.profile import Capsule, RobotProfile

DEFAULT_MARGIN_M = 0.01


def _solid_geometry(solid: Prism | Extrusion) -> fcl.Convex:
    """A swept convex polygon as fcl's Convex: its faces counter-clockwise seen from outside."""
    faces = swept_faces(len(solid.polygon_m))
    flat = [k for face in faces for k in (len(face), *face)]
    return fcl.Convex(solid.vertices_m(), len(faces), np.array(flat, dtype=np.int64))


def _box_object(box: Box) -> fcl.CollisionObject:
    yaw = math.radians(box.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return fcl.CollisionObject(fcl.Box(*box.size_m), fcl.Transform(rot, np.array(box.center_m, dtype=float)))


def _sphere_object(fruit: Fruit) -> fcl.CollisionObject:
    return fcl.CollisionObject(fcl.Sphere(fruit.radius_m), fcl.Transform(np.array(fruit.position_m, dtype=float)))


def _octree_object(cloud: OccupancyField) -> fcl.CollisionObject:
    """A cloud's occupied voxels as fcl's OcTree (octomap's leaves are exactly its voxels)."""
    data = np.frombuffer(octree_data(cloud), dtype=np.int8).tolist()  # fcl reads a vector of (signed) char
    return fcl.CollisionObject(fcl.OcTree(cloud.resolution_m, data), fcl.Transform())


def with_attached(profile: RobotProfile, fruit: Fruit) -> RobotProfile:
    """The profile with a grasped fruit as one more capsule: a ball of its radius at the TCP."""
    tcp = np.array(profile.tcp_m, dtype=float)
    tcp.flags.writeable = False
    ball = Capsule(f"attached {fruit.name}", profile.dof, fruit.radius_m, tcp, tcp)
    return replace(profile, capsules=(*profile.capsules, ball))


def _axis_to_z(direction: np.ndarray) -> np.ndarray:
    """A rotation taking local +z to `direction` (unit), for fcl's z-aligned capsules."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class Constraint:
    """One distance the world watches: a robot capsule against an obstacle or another capsule."""

    capsule: int
    other: int  # obstacle index, or capsule index when `self_pair`
    self_pair: bool


@dataclass(frozen=True)
class Contact:
    """The closest violation in a configuration: which link, what it hits, how deep."""

    link: str
    other: str
    distance_m: float
    margin_m: float

    def describe(self) -> str:
        if self.distance_m < 0:
            return f"{self.link} collides with {self.other}"
        return (
            f"{self.link} is {self.distance_m * 1000:.1f} mm from {self.other}, "
            f"inside the {self.margin_m * 1000:.0f} mm safety margin"
        )


class CollisionWorld:
    """Distances between the robot and a scene, for one configuration at a time."""

    def __init__(
        self,
        profile: RobotProfile,
        scene: Scene,
        margin_m: float = DEFAULT_MARGIN_M,
        fruit_obstacles: tuple[Fruit, ...] = (),
        attached: Fruit | None = None,
    ):
        """`fruit_obstacles`: fruits that are obstacles (spheres); `attached`: the fruit in the
        gripper (its own ball at the TCP, checked against everything but the gripper and wrist)."""
        if not (margin_m > 0 and math.isfinite(margin_m)):
            raise InputError(f"margin_m: expected a distance > 0 m, got {margin_m!r}")
        if attached is not None:
            profile = with_attached(profile, attached)
        self.profile = profile
        self.scene = scene
        self.margin_m = float(margin_m)
        self.kin = Kinematics(profile)
        self.fruit_obstacles = tuple(fruit_obstacles)
        self.obstacle_names = (
            scene.obstacle_names + tuple(f"fruit {f.name}" for f in fruit_obstacles) + scene.cloud_names
        )
        self._obstacles = [fcl.CollisionObject(_solid_geometry(p), fcl.Transform()) for p in scene.solids]
        self._obstacles += [_box_object(b) for b in scene.boxes]
        self._obstacles += [_sphere_object(f) for f in fruit_obstacles]
        self._obstacles += [_octree_object(c) for c in scene.clouds]  # last: the kernel's kind 3

        caps = profile.capsules
        self.capsule_names = tuple(c.name for c in caps)
        self._frame = np.array([c.frame for c in caps])
        self._cap_objects = []
        local_rot, local_center, half = [], [], []
        for c in caps:
            axis = c.to_m - c.from_m
            length = float(np.linalg.norm(axis))
            half.append(length / 2)
            local_rot.append(_axis_to_z(axis) if length > 1e-12 else np.eye(3))
            local_center.append((c.from_m + c.to_m) / 2.0)
            shape = fcl.Capsule(c.radius_m, length) if length > 1e-12 else fcl.Sphere(c.radius_m)
            self._cap_objects.append(fcl.CollisionObject(shape, fcl.Transform()))
        self._local_rot = np.stack(local_rot)
        self._local_center = np.stack(local_center)
        self._half_length = np.array(half)
        self._kernel = None
        self._req = fcl.DistanceRequest()
        self._collision_req = fcl.CollisionRequest()
        self.n_distance_calls = 0
        self.n_collide_calls = 0

        # Static capsules (frame 0) never move: check them against the obstacles once, here.
        moving = [k for k, c in enumerate(caps) if c.frame > 0]
        static = [k for k, c in enumerate(caps) if c.frame == 0]
        if static:
            self._place(np.zeros(profile.dof)[None], static)
            for k in static:
                for o, obj in enumerate(self._obstacles):
                    d = self._distance(self._cap_objects[k], obj)
                    if d <= 0:
                        raise InputError(
                            f"scene {scene.name!r}: obstacle {self.obstacle_names[o]!r} intersects the "
                            f"robot's {caps[k].name} (fixed to the base); move the obstacle"
                        )
        constraints = [Constraint(k, o, False) for k in moving for o in range(len(self._obstacles))]
        # Self-collision between capsules that are not neighbours in the chain.
        constraints += [
            Constraint(k, j, True)
            for k in range(len(caps))
            for j in range(k + 2, len(caps))
            if caps[k].frame != caps[j].frame
        ]
        self.constraints = tuple(constraints)
        rho_caps = displacement_radii(profile)  # (n_caps, dof)
        rho = np.zeros((len(constraints), profile.dof))
        for i, c in enumerate(constraints):
            if c.self_pair:
                # Distance between two capsules depends only on their relative pose: joints between them.
                f_lo = caps[c.capsule].frame
                rho[i, f_lo:] = rho_caps[c.other, f_lo:]
            else:
                rho[i] = rho_caps[c.capsule]
        self.rho = rho
        # Per constraint: the two fcl objects, and the capsules whose pose it reads.
        self._pairs = [
            (self._cap_objects[c.capsule], self._cap_objects[c.other] if c.self_pair else self._obstacles[c.other])
            for c in constraints
        ]
        self._moves = [(c.capsule, c.other) if c.self_pair else (c.capsule,) for c in constraints]
        first_cloud = len(self._obstacles) - len(scene.clouds)
        # Per constraint: against a cloud's OcTree (where fcl's distance is dear: clear_at_placed).
        self.cloud_constraints = np.array([not c.self_pair and c.other >= first_cloud for c in constraints], dtype=bool)

    # --- low level -------------------------------------------------------------------------
    def _distance(self, a: fcl.CollisionObject, b: fcl.CollisionObject) -> float:
        self.n_distance_calls += 1
        return fcl.distance(a, b, self._req, fcl.DistanceResult())

    def capsule_poses(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (N, n_caps, 3, 3) and centres (N, n_caps, 3) of the capsules."""
        rot, pos = self.kin.frames(q_rad)
        r = rot[:, self._frame]  # (N, C, 3, 3)
        centers = pos[:, self._frame] + np.einsum("ncij,cj->nci", r, self._local_center)
        return np.matmul(r, self._local_rot[None]), centers

    def segments(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The capsules' axes for configurations (N, dof): end points a, b (N, n_caps, 3)."""
        rot, center = self.capsule_poses(np.atleast_2d(q_rad))
        axis = rot[..., :, 2] * self._half_length[None, :, None]
        return center - axis, center + axis

    @property
    def kernel(self):
        """The compiled distance kernel on this world (daemon.core.kernel), built on first use."""
        if self._kernel is None:
            from daemon.core.kernel import KernelScene

            self._kernel = KernelScene(self)
        return self._kernel

    def distances_batch(self, q_rad: np.ndarray) -> np.ndarray:
        """(N, constraints) with python-fcl, one configuration after another (the reference)."""
        return np.stack([self.distances(q) for q in np.atleast_2d(q_rad)])

    def kernel_distances(self, q_rad: np.ndarray) -> np.ndarray:
        """(N, constraints) lower bounds of the distances (never above fcl's), batched."""
        return self.kernel.distances_at(q_rad)

    def _place(self, q_rad: np.ndarray, capsules) -> None:
        rot, center = self.capsule_poses(q_rad)
        self.place_poses(rot[0], center[0], capsules)

    def place_poses(self, rot: np.ndarray, center: np.ndarray, capsules=None) -> None:
        """Move the fcl capsules to poses from `capsule_poses` (one configuration's rows)."""
        for k in range(len(self._cap_objects)) if capsules is None else capsules:
            obj = self._cap_objects[k]
            obj.setRotation(rot[k])
            obj.setTranslation(center[k])

    # --- queries ---------------------------------------------------------------------------
    def distances(self, q_rad: np.ndarray, which=None) -> np.ndarray:
        """Distances (m, negative when penetrating) of the constraints `which` (default: all)."""
        idx = range(len(self.constraints)) if which is None else which
        self._place(np.asarray(q_rad, dtype=float)[None], range(len(self._cap_objects)))
        return np.array(self.distances_at_placed(idx), dtype=float)

    def distances_at_placed(self, which) -> list[float]:
        """Distances of constraints `which` with the capsules as last placed (hot path)."""
        req, pairs, dist, result = self._req, self._pairs, fcl.distance, fcl.DistanceResult
        self.n_distance_calls += len(which)
        return [dist(pairs[i][0], pairs[i][1], req, result()) for i in which]

    def clear_at_placed(self, which, at_least_m) -> list[bool]:
        """For each constraint of `which` (a capsule and an obstacle), whether they are farther
        than at_least_m (> 0, one per constraint) apart, the capsules as last placed: no contact
        of fcl's capsule swollen by that much (its axis's at_least_m + radius neighbourhood, so
        exactly distance > at_least_m) with the obstacle."""
        out = []
        req, collide, result = self._collision_req, fcl.collide, fcl.CollisionResult
        for i, grow in zip(which, at_least_m, strict=True):
            c = self.constraints[i]
            placed = self._cap_objects[c.capsule]
            radius = self.profile.capsules[c.capsule].radius_m + float(grow)
            length = 2.0 * self._half_length[c.capsule]
            shape = fcl.Capsule(radius, length) if length > 1e-12 else fcl.Sphere(radius)
            swollen = fcl.CollisionObject(shape, placed.getTransform())
            self.n_collide_calls += 1
            out.append(collide(swollen, self._obstacles[c.other], req, result()) == 0)
        return out

    def capsules_of(self, which) -> set[int]:
        """The capsules that constraints `which` read."""
        return {k for i in which for k in self._moves[i]}

    def place(self, q_rad: np.ndarray) -> None:
        self._place(np.asarray(q_rad, dtype=float)[None], range(len(self._cap_objects)))

    def describe(self, constraint_index: int, distance_m: float) -> Contact:
        c = self.constraints[constraint_index]
        other = (
            f"the robot's {self.capsule_names[c.other]}"
            if c.self_pair
            else f"obstacle {self.obstacle_names[c.other]!r}"
        )
        return Contact(self.capsule_names[c.capsule], other, float(distance_m), self.margin_m)

    def contact(self, q_rad: np.ndarray) -> Contact | None:
        """The worst violation of the safety margin in a configuration, or None when it is clear."""
        d = self.distances(q_rad)
        if d.size == 0:
            return None
        i = int(np.argmin(d))
        return self.describe(i, d[i]) if d[i] < self.margin_m else None

    def is_valid(self, q_rad: np.ndarray) -> bool:
        q = np.asarray(q_rad, dtype=float)
        return bool(self.profile.within_limits(q)) and self.contact(q) is None

    def require_valid(self, q_rad: np.ndarray, what: str) -> None:
        """Raise InvalidConfigurationError naming the joint limit or the contact."""
        q = np.asarray(q_rad, dtype=float)
        problems = self.profile.limit_violations(q, what)
        if problems:
            raise InvalidConfigurationError("; ".join(problems))
        contact = self.contact(q)
        if contact is not None:
            deg = ", ".join(f"{v:.2f}" for v in np.degrees(q))
            raise InvalidConfigurationError(f"{what} [{deg}] deg is in collision: {contact.describe()}")
