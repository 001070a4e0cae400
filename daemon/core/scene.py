"""Scenes: plant obstacles, boxes (cart, floor) and fruits, read from TOML or JSON.

A plant is the paper's "cylinder whose top and bottom are polygons": a vertical prism with a
convex polygonal cross-section. All coordinates are in metres in the robot base frame (frame 0).

File format (TOML shown; JSON has the same keys):

    name = "greenhouse row 3"            # optional
    [[obstacle]]
    name = "plant-a"
    polygon = [[0.55, -0.35], [0.75, -0.35], [0.75, -0.05], [0.55, -0.05]]
    z = [-0.45, 1.2]                     # [bottom, top]
    [[extrusion]]                        # a planar convex polygon swept along a vector: a stem,
    name = "stake"                       # a leaf or a stake at any angle
    polygon = [[0.6, 0.3, -0.4], [0.62, 0.3, -0.4], [0.61, 0.32, -0.4]]
    sweep = [0.05, 0.0, 1.2]             # m; the solid is every corner + t sweep, 0 <= t <= 1
    [[box]]
    name = "floor"
    center = [0.0, 0.0, -0.5]
    size = [4.0, 4.0, 0.1]
    yaw_deg = 0.0                        # optional
    [[fruit]]
    name = "tomato-1"
    position = [0.5, -0.2, 0.3]
    radius = 0.035                       # optional, m
    approach = [1.0, 0.0, 0.0]           # optional: gripper axis at the grasp (default horizontal,
                                         # away from the base)
    [drop]                               # optional: where the gripper opens over the crate
    position = [0.0, -0.42, 0.05]        # TCP, m
    approach = [0.0, 0.0, -1.0]          # optional, default pointing down
    [[cloud]]                            # a depth camera's points, metres, base frame
    name = "plant-b"
    file = "plant-b.npy"                 # .npy (N x 3), .ply or .pcd, relative to this file;
                                         # or points = [[x, y, z], ...], or points_b64 = "..."
                                         # (base64 of float32 x, y, z: scene.points_b64)
    resolution_m = 0.015                 # optional: the voxel size (daemon.core.occupancy)

Fruits are spheres: in the pick cycle (daemon.core.cycle) every fruit not being picked is an
obstacle, and a grasped fruit travels with the gripper until it is released at the drop.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from daemon.core.cloud_io import read_cloud
from daemon.core.occupancy import DEFAULT_CLOUD_RESOLUTION_M, OccupancyField, occupancy_from_points, without_fruits
from daemon.core.swept import ring_normal, swept_vertices
from mk2spec.errors import InputError

# A coordinate beyond this is almost surely in mm (or cm), not m: the arm reaches under 1 m.
MAX_COORDINATE_M = 20.0


@dataclass(frozen=True)
class Prism:
    """A vertical prism: convex polygon (counter-clockwise, m) extruded from z_min_m to z_max_m."""

    name: str
    polygon_m: tuple[tuple[float, float], ...]
    z_min_m: float
    z_max_m: float

    def ring_m(self) -> np.ndarray:
        """(n, 3): the bottom face's corners, counter-clockwise seen from above."""
        ring = np.array(self.polygon_m, dtype=float)
        return np.column_stack([ring, np.full(len(ring), self.z_min_m)])

    def sweep_vector_m(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.z_max_m - self.z_min_m])

    def vertices_m(self) -> np.ndarray:
        """(2n, 3): the bottom ring then the top ring."""
        return swept_vertices(self.ring_m(), self.sweep_vector_m())


@dataclass(frozen=True)
class Extrusion:
    """A planar convex polygon swept along a vector (daemon.core.swept): a stem, shoot or leaf at
    any angle, a tilted stake. `polygon_m` turns counter-clockwise about its plane's normal on the
    side the sweep points to; the solid is every p + t sweep_m, p in the polygon, 0 <= t <= 1. A
    Prism is the one whose sweep is vertical."""

    name: str
    polygon_m: tuple[tuple[float, float, float], ...]
    sweep_m: tuple[float, float, float]

    def ring_m(self) -> np.ndarray:
        return np.array(self.polygon_m, dtype=float)

    def sweep_vector_m(self) -> np.ndarray:
        return np.array(self.sweep_m, dtype=float)

    def vertices_m(self) -> np.ndarray:
        return swept_vertices(self.ring_m(), self.sweep_vector_m())


@dataclass(frozen=True)
class Box:
    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_deg: float = 0.0


DEFAULT_FRUIT_RADIUS_M = 0.035
DEFAULT_DROP_APPROACH = (0.0, 0.0, -1.0)
MAX_FRUIT_RADIUS_M = 0.25
CRATE_SIZE_M = (0.40, 0.30, 0.25)  # drawn only (Drop.crate)


@dataclass(frozen=True)
class Fruit:
    name: str
    position_m: tuple[float, float, float]
    radius_m: float = DEFAULT_FRUIT_RADIUS_M
    approach: tuple[float, float, float] | None = None  # None: horizontal, away from the base


@dataclass(frozen=True)
class Drop:
    """Where the gripper opens over the crate: the TCP position and the gripper axis there."""

    position_m: tuple[float, float, float]
    approach: tuple[float, float, float] = DEFAULT_DROP_APPROACH

    def crate(self) -> Box:
        """The crate as pictures and viewers draw it: the scene gives only the drop point, so a box
        of CRATE_SIZE_M whose top is 5 cm below it (not an obstacle: the planner never sees it)."""
        x, y, z = self.position_m
        return Box("crate", (x, y, z - 0.5 * CRATE_SIZE_M[2] - 0.05), CRATE_SIZE_M)


@dataclass(frozen=True)
class Scene:
    name: str = "scene"
    prisms: tuple[Prism, ...] = ()
    boxes: tuple[Box, ...] = ()
    fruits: tuple[Fruit, ...] = ()
    source: str = field(default="<memory>", compare=False)
    drop: Drop | None = None
    clouds: tuple[OccupancyField, ...] = ()  # point clouds' occupied voxels (daemon.core.occupancy)
    extrusions: tuple[Extrusion, ...] = ()

    @property
    def solids(self) -> tuple[Prism | Extrusion, ...]:
        """The swept polygons, in the order of obstacle_names: the prisms, then the extrusions."""
        return (*self.prisms, *self.extrusions)

    def fruit(self, name: str) -> Fruit:
        for f in self.fruits:
            if f.name == name:
                return f
        known = ", ".join(f.name for f in self.fruits) or "none"
        raise InputError(f"fruit {name!r} is not in scene {self.name!r} (fruits: {known})")

    def cycle_fruits(self, names: list[str] | None, picked: set[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The fruits a pick cycle picks (`names`, default every fruit; InputError without a drop or
        fruits, or for a name not here) and those still on the plant, obstacles to it whether asked
        for or not (the ones `picked` since the scene was set are gone)."""
        if self.drop is None:
            raise InputError(f"pick: scene {self.name!r} has no [drop] (where the gripper opens over the crate)")
        if not self.fruits:
            raise InputError(f"pick: scene {self.name!r} has no fruits")
        chosen = [f.name for f in self.fruits] if not names else list(dict.fromkeys(names))
        for n in chosen:
            self.fruit(n)  # InputError naming the fruits there are
        on_plant = tuple(f.name for f in self.fruits if f.name in chosen or f.name not in picked)
        return tuple(chosen), on_plant

    @property
    def obstacle_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.solids) + tuple(b.name for b in self.boxes)

    @property
    def cloud_names(self) -> tuple[str, ...]:
        return tuple(f"cloud {c.name}" for c in self.clouds)

    def with_cloud_files(self, paths, resolution_m: float = DEFAULT_CLOUD_RESOLUTION_M) -> Scene:
        """The scene with each file's cloud added (named by the file's stem; `pickctl --cloud`)."""
        names = set(self.obstacle_names) | {f.name for f in self.fruits} | {c.name for c in self.clouds}
        clouds = list(self.clouds)
        for path in paths:
            name = Path(path).stem
            if name in names:
                raise InputError(f"--cloud {path}: the name {name!r} is already used in scene {self.name!r}")
            names.add(name)
            field = occupancy_from_points(read_cloud(path), resolution_m, f"--cloud {path}")
            clouds.append(without_fruits(replace(field, name=name), self.fruits))
        return replace(self, clouds=tuple(clouds))

    def to_dict(self) -> dict[str, Any]:
        """The file format as a mapping (round-trips through parse_scene)."""
        out: dict[str, Any] = {"name": self.name}
        out["obstacle"] = [
            {"name": p.name, "polygon": [list(v) for v in p.polygon_m], "z": [p.z_min_m, p.z_max_m]}
            for p in self.prisms
        ]
        out["extrusion"] = [
            {"name": e.name, "polygon": [list(v) for v in e.polygon_m], "sweep": list(e.sweep_m)}
            for e in self.extrusions
        ]
        out["box"] = [
            {"name": b.name, "center": list(b.center_m), "size": list(b.size_m), "yaw_deg": b.yaw_deg}
            for b in self.boxes
        ]
        out["fruit"] = []
        for f in self.fruits:
            item: dict[str, Any] = {"name": f.name, "position": list(f.position_m), "radius": f.radius_m}
            if f.approach is not None:
                item["approach"] = list(f.approach)
            out["fruit"].append(item)
        if self.drop is not None:
            out["drop"] = {"position": list(self.drop.position_m), "approach": list(self.drop.approach)}
        if self.clouds:  # as the occupied voxels' centres: the same voxels again at the same resolution
            out["cloud"] = [
                {"name": c.name, "resolution_m": c.resolution_m, "points": c.occupied_centres_m().tolist()}
                for c in self.clouds
            ]
        return out


_TOP_KEYS = {"name", "description", "obstacle", "extrusion", "box", "fruit", "drop", "cloud"}
_OBSTACLE_KEYS = {"name", "polygon", "z"}
_EXTRUSION_KEYS = {"name", "polygon", "sweep"}
_BOX_KEYS = {"name", "center", "size", "yaw_deg"}
_FRUIT_KEYS = {"name", "position", "radius", "approach"}
_DROP_KEYS = {"position", "approach"}
_CLOUD_KEYS = {"name", "file", "points", "points_b64", "resolution_m"}
_OPTIONAL_KEYS = {"yaw_deg", "radius", "approach", "file", "points", "points_b64", "resolution_m"}
_CLOUD_SOURCES = ("file", "points", "points_b64")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _coords(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n or not all(_is_number(v) for v in value):
        raise InputError(f"{where}: expected {n} finite numbers in m, got {value!r}")
    for v in value:
        if abs(v) > MAX_COORDINATE_M:
            raise InputError(
                f"{where}: {v} is beyond {MAX_COORDINATE_M} m; coordinates are in metres (was this given in mm?)"
            )
    return tuple(float(v) for v in value)


def _items(data: dict, key: str, allowed: set[str], where: str) -> list[tuple[str, dict]]:
    raw = data.get(key, [])
    if not isinstance(raw, list):
        raise InputError(f"{where}.{key}: expected a list of tables, got {type(raw).__name__}")
    out = []
    for i, item in enumerate(raw):
        label = f"{where}.{key}[{i}]"
        if not isinstance(item, dict):
            raise InputError(f"{label}: expected a table, got {item!r}")
        name = item.get("name")
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{label}: missing or empty 'name'")
        label = f"{where}.{key}[{i}] ({name})"
        unknown = sorted(set(item) - allowed)
        if unknown:
            raise InputError(f"{label}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
        for k in allowed - _OPTIONAL_KEYS:
            if k not in item:
                raise InputError(f"{label}: missing key '{k}'")
        out.append((label, item))
    return out


def convex_ccw(points: list[tuple[float, float]], where: str) -> tuple[tuple[float, float], ...]:
    """Validate a convex polygon and return it counter-clockwise; errors name the bad vertex."""
    order = convex_order(points, where)
    return tuple((float(points[i][0]), float(points[i][1])) for i in order)


def convex_order(points, where: str, shown=None) -> list[int]:
    """The indices of a strictly convex polygon's vertices (x, y) counter-clockwise; InputError
    naming the bad vertex as `shown` gives it (default: as given)."""
    shown = points if shown is None else shown
    if len(points) < 3:
        raise InputError(f"{where}.polygon: a polygon needs at least 3 vertices, got {len(points)}")
    pts = np.array(points, dtype=float)
    area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
    if abs(area2) < 1e-8:
        raise InputError(f"{where}.polygon: degenerate polygon (zero area)")
    order = list(range(len(pts)))[:: 1 if area2 > 0 else -1]
    pts = pts[order]
    n = len(pts)
    for i in range(n):
        a, b, c = pts[i - 1], pts[i], pts[(i + 1) % n]
        if np.linalg.norm(b - a) < 1e-6:
            raise InputError(f"{where}.polygon: repeated vertex {list(shown[order[i]])}")
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        if cross <= 1e-10:
            kind = "collinear" if abs(cross) <= 1e-10 else "reflex (the polygon is not convex)"
            raise InputError(
                f"{where}.polygon: vertex {list(shown[order[i]])} is {kind}; polygons must be strictly convex"
            )
    # A strictly left-turning closed ring can still wind twice (a pentagram): total turning must be 2 pi.
    edges = np.roll(pts, -1, axis=0) - pts
    ang = np.arctan2(edges[:, 1], edges[:, 0])
    turning = np.sum(np.mod(np.diff(np.append(ang, ang[0])), 2 * math.pi))
    if abs(turning - 2 * math.pi) > 1e-6:
        raise InputError(f"{where}.polygon: the polygon winds more than once (self-intersecting)")
    return order


# A corner farther than this from its polygon's plane is an error; a sweep shorter than this
# across the plane too (a leaf is ~0.3 mm thick: model it thicker).
PLANE_TOLERANCE_M = 1e-5
MIN_THICKNESS_M = 1e-4


def _extrusion(item: dict, label: str) -> Extrusion:
    """An [[extrusion]]: `polygon` (planar, convex, [x, y, z] in m) swept along `sweep`."""
    poly = item["polygon"]
    if not isinstance(poly, list):
        raise InputError(f"{label}.polygon: expected a list of [x, y, z] in m, got {poly!r}")
    corners = [_coords(v, 3, f"{label}.polygon[{j}]") for j, v in enumerate(poly)]
    sweep = np.array(_coords(item["sweep"], 3, f"{label}.sweep"))
    if len(corners) < 3:
        raise InputError(f"{label}.polygon: a polygon needs at least 3 vertices, got {len(corners)}")
    pts = np.array(corners)
    normal = ring_normal(pts)
    if not normal.any():
        raise InputError(f"{label}.polygon: degenerate polygon (zero area)")
    centre = pts.mean(axis=0)
    off = np.abs((pts - centre) @ normal)
    if off.max() > PLANE_TOLERANCE_M:
        j = int(np.argmax(off))
        raise InputError(
            f"{label}.polygon[{j}]: {list(corners[j])} is {off[j] * 1e3:.3f} mm off the polygon's plane "
            f"(at most {PLANE_TOLERANCE_M * 1e3:.2f} mm)"
        )
    thickness = float(sweep @ normal)
    if abs(thickness) < MIN_THICKNESS_M:
        raise InputError(
            f"{label}.sweep: {sweep.tolist()} crosses the polygon's plane by {abs(thickness) * 1e3:.3f} mm "
            f"(at least {MIN_THICKNESS_M * 1e3:.1f} mm: a sweep along the plane makes no solid)"
        )
    if thickness < 0:
        normal = -normal
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    flat = np.column_stack([(pts - centre) @ u, (pts - centre) @ np.cross(normal, u)])
    order = convex_order(flat.tolist(), label, shown=corners)
    return Extrusion(item["name"], tuple(corners[i] for i in order), tuple(float(v) for v in sweep))


def parse_scene(data: Any, source: str = "scene", files: bool = True, cloud_builder=None) -> Scene:
    """Build a Scene from a parsed TOML/JSON mapping; every error names the item and field.
    `files`: a cloud may name a file (relative to `source`); False for a scene that came over the
    control socket (the daemon reads no file a client names). `cloud_builder(item, label, source)`:
    builds a cloud's field instead of a build from its points (daemon.core.scene_edit: the
    fields of clouds a scene.update leaves alone, the next frame of one it replaces)."""
    build = _cloud if cloud_builder is None else cloud_builder
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a table/object at the top level")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise InputError(f"{source}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(_TOP_KEYS))})")
    seen: dict[str, str] = {}

    def unique(name: str, label: str) -> None:
        if name in seen:
            raise InputError(f"{label}: name {name!r} is already used by {seen[name]}")
        seen[name] = label

    prisms = []
    for label, item in _items(data, "obstacle", _OBSTACLE_KEYS, source):
        unique(item["name"], label)
        poly = item["polygon"]
        if not isinstance(poly, list):
            raise InputError(f"{label}.polygon: expected a list of [x, y] in m, got {poly!r}")
        pts = [_coords(v, 2, f"{label}.polygon[{j}]") for j, v in enumerate(poly)]
        z = _coords(item["z"], 2, f"{label}.z")
        if not z[0] < z[1]:
            raise InputError(f"{label}.z: bottom {z[0]} m must be below top {z[1]} m")
        prisms.append(Prism(item["name"], convex_ccw(pts, label), z[0], z[1]))
    extrusions = []
    for label, item in _items(data, "extrusion", _EXTRUSION_KEYS, source):
        unique(item["name"], label)
        extrusions.append(_extrusion(item, label))
    boxes = []
    for label, item in _items(data, "box", _BOX_KEYS, source):
        unique(item["name"], label)
        center = _coords(item["center"], 3, f"{label}.center")
        size = _coords(item["size"], 3, f"{label}.size")
        if min(size) <= 0:
            raise InputError(f"{label}.size: every edge must be > 0 m, got {list(size)}")
        yaw = item.get("yaw_deg", 0.0)
        if not _is_number(yaw):
            raise InputError(f"{label}.yaw_deg: expected a number in deg, got {yaw!r}")
        boxes.append(Box(item["name"], center, size, float(yaw)))
    fruits = []
    for label, item in _items(data, "fruit", _FRUIT_KEYS, source):
        unique(item["name"], label)
        radius = item.get("radius", DEFAULT_FRUIT_RADIUS_M)
        if not _is_number(radius) or not 0 < radius <= MAX_FRUIT_RADIUS_M:
            raise InputError(f"{label}.radius: expected a radius in m in (0, {MAX_FRUIT_RADIUS_M}], got {radius!r}")
        approach = _direction(item["approach"], f"{label}.approach") if "approach" in item else None
        fruits.append(Fruit(item["name"], _coords(item["position"], 3, f"{label}.position"), float(radius), approach))
    clouds = []
    for label, item in _items(data, "cloud", _CLOUD_KEYS, source):
        unique(item["name"], label)
        if "file" in item and not files:
            raise InputError(f"{label}.file: a scene sent to pickd carries its clouds' points ('points'), not a file")
        clouds.append(build(item, label, source))
    drop = _drop(data["drop"], f"{source}.drop") if "drop" in data else None
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise InputError(f"{source}.name: expected a string, got {name!r}")
    clouds = [without_fruits(c, fruits) for c in clouds]  # a fruit's own points: no obstacle to its grasp
    return Scene(name, tuple(prisms), tuple(boxes), tuple(fruits), source, drop, tuple(clouds), tuple(extrusions))


def points_b64(points_m) -> str:
    """N x 3 points (m) as a cloud's `points_b64`: base64 of little-endian float32 x, y, z, 12
    bytes a point (a third of the points as JSON numbers take, in a request's 1 MB)."""
    return base64.b64encode(np.ascontiguousarray(points_m, dtype="<f4").tobytes()).decode("ascii")


def _points_from_b64(value: Any, where: str) -> np.ndarray:
    if not isinstance(value, str):
        raise InputError(f"{where}: expected base64 text of float32 x, y, z, got {type(value).__name__}")
    try:
        raw = base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InputError(f"{where}: not base64 ({exc})") from None
    if len(raw) % 12:
        raise InputError(f"{where}: {len(raw)} bytes is not a whole number of points (12 bytes each: float32 x, y, z)")
    return np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(float)


def _cloud(item: dict, label: str, source: str) -> OccupancyField:
    """A [[cloud]]: `file` (relative to the scene file), inline `points` or `points_b64`, in the
    base frame."""
    points, resolution = cloud_item_points(item, label, source)
    return replace(occupancy_from_points(points, resolution, label), name=item["name"])


def cloud_item_points(item: dict, label: str, source: str = "scene") -> tuple[Any, float]:
    """A [[cloud]] item's points (not yet checked: occupancy does) and its resolution."""
    given = [k for k in _CLOUD_SOURCES if k in item]
    if len(given) != 1:
        raise InputError(
            f"{label}: give exactly one of 'file' (a .npy, .ply or .pcd), 'points' or 'points_b64' "
            f"(got {', '.join(given) or 'none'})"
        )
    resolution = item.get("resolution_m", DEFAULT_CLOUD_RESOLUTION_M)
    if not _is_number(resolution):
        raise InputError(f"{label}.resolution_m: expected a number in m, got {resolution!r}")
    if "file" in item:
        if not isinstance(item["file"], str):
            raise InputError(f"{label}.file: expected a path, got {item['file']!r}")
        points = read_cloud(Path(source).parent / item["file"])
    elif "points_b64" in item:
        points = _points_from_b64(item["points_b64"], f"{label}.points_b64")
    else:
        points = item["points"]
    return points, float(resolution)


def _direction(value: Any, where: str) -> tuple[float, float, float]:
    """A direction: three finite numbers, not all zero; returned as a unit vector."""
    if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(_is_number(v) for v in value):
        raise InputError(f"{where}: expected a direction [x, y, z] of 3 finite numbers, got {value!r}")
    norm = math.sqrt(sum(float(v) ** 2 for v in value))
    if norm < 1e-9:
        raise InputError(f"{where}: the direction {list(value)} has zero length")
    return tuple(float(v) / norm for v in value)


def _drop(value: Any, where: str) -> Drop:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a table with position (and approach), got {value!r}")
    unknown = sorted(set(value) - _DROP_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(_DROP_KEYS))})")
    if "position" not in value:
        raise InputError(f"{where}: missing key 'position'")
    position = _coords(value["position"], 3, f"{where}.position")
    approach = _direction(value["approach"], f"{where}.approach") if "approach" in value else DEFAULT_DROP_APPROACH
    return Drop(position, approach)


def scene_from_text(text: str, source: str, fmt: str) -> Scene:
    try:
        data = json.loads(text) if fmt == "json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"scene {source}: not valid {fmt.upper()}: {exc}") from None
    return parse_scene(data, source)


def load_scene(path: str | Path) -> Scene:
    """Read a scene file; the format follows the suffix (.json, else TOML)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"scene {path}: file not found") from None
    except OSError as exc:
        raise InputError(f"scene {path}: cannot read: {exc.strerror}") from None
    return scene_from_text(text, str(path), "json" if path.suffix.lower() == ".json" else "toml")


def default_scene() -> Scene:
    """The shipped greenhouse scene (like the paper's Fig. 3): two tomato plants side by side."""
    text = resources.files("daemon.core.scenes").joinpath("greenhouse.toml").read_text()
    return scene_from_text(text, "greenhouse.toml", "toml")
