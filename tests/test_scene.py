import json

import numpy as np
import pytest

from daemon.core.scene import load_scene, parse_scene, scene_from_text
from mk2spec.errors import InputError

PLANT = {"name": "p", "polygon": [[0.6, -0.1], [0.8, -0.1], [0.8, 0.1], [0.6, 0.1]], "z": [-0.5, 1.0]}


def test_default_scene_is_two_plants_with_fruits(scene):
    assert [p.name for p in scene.prisms] == ["plant-a", "plant-b"]
    assert {b.name for b in scene.boxes} == {"cart", "crate", "floor"}
    assert len(scene.fruits) == 3 and all(f.radius_m == 0.035 and f.approach is None for f in scene.fruits)
    assert scene.drop is not None and scene.drop.approach == (0.0, 0.0, -1.0)
    # The plants stand side by side in front of the robot (+x), one on each side of the x axis.
    a, b = scene.prisms
    assert min(x for x, _ in a.polygon_m) > 0.5 and max(y for _, y in a.polygon_m) < 0
    assert min(y for _, y in b.polygon_m) > 0


def test_toml_and_json_read_the_same(tmp_path, scene):
    data = scene.to_dict()
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    again = load_scene(path)
    assert again.prisms == scene.prisms and again.boxes == scene.boxes and again.fruits == scene.fruits
    assert again.drop == scene.drop


def test_clockwise_polygons_are_turned_counter_clockwise():
    s = parse_scene({"obstacle": [{**PLANT, "polygon": PLANT["polygon"][::-1]}]})
    assert s.prisms[0].polygon_m == ((0.6, -0.1), (0.8, -0.1), (0.8, 0.1), (0.6, 0.1))


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"polygon": [[0.6, -0.1], [0.8, -0.1], [0.65, 0.0], [0.8, 0.1], [0.6, 0.1]]},
            r"obstacle\[0\] \(p\)\.polygon: vertex \[0\.65, 0\.0\] is reflex \(the polygon is not convex\)",
        ),
        ({"polygon": [[0.6, 0.0], [0.7, 0.0], [0.8, 0.0]]}, r"\(p\)\.polygon: degenerate polygon \(zero area\)"),
        ({"polygon": [[0.6, 0.0], [0.7, 0.0]]}, r"at least 3 vertices, got 2"),
        ({"polygon": [[600, -100], [800, -100], [800, 100]]}, r"polygon\[0\]: 600 is beyond 20.0 m; .*mm\?"),
        ({"z": [1.0, -0.5]}, r"\(p\)\.z: bottom 1.0 m must be below top -0.5 m"),
        ({"z": [0.0]}, r"\(p\)\.z: expected 2 finite numbers in m, got \[0.0\]"),
        ({"height": 2.0}, r"\(p\): unknown key\(s\) height"),
    ],
)
def test_bad_obstacles_name_the_item_and_field(change, message):
    with pytest.raises(InputError, match=message):
        parse_scene({"obstacle": [{**PLANT, **change}]})


def test_self_intersecting_star_is_refused():
    import math

    star = [[0.7 + 0.1 * math.cos(math.radians(a)), 0.1 * math.sin(math.radians(a))] for a in range(0, 720, 144)]
    with pytest.raises(InputError, match="winds more than once"):
        parse_scene({"obstacle": [{**PLANT, "polygon": star}]})


def test_duplicate_names_and_unknown_top_keys():
    with pytest.raises(InputError, match=r"fruit\[0\] \(p\): name 'p' is already used by scene.obstacle\[0\] \(p\)"):
        parse_scene({"obstacle": [PLANT], "fruit": [{"name": "p", "position": [0.5, 0, 0]}]})
    with pytest.raises(InputError, match=r"scene: unknown key\(s\) obstacles"):
        parse_scene({"obstacles": [PLANT]})


def test_box_and_fruit_fields():
    with pytest.raises(InputError, match=r"box\[0\] \(cart\)\.size: every edge must be > 0 m"):
        parse_scene({"box": [{"name": "cart", "center": [0, 0, 0], "size": [1, 0, 1]}]})
    with pytest.raises(InputError, match=r"fruit\[0\] \(t\): missing key 'position'"):
        parse_scene({"fruit": [{"name": "t"}]})


def test_malformed_file_text():
    with pytest.raises(InputError, match=r"scene x.toml: not valid TOML"):
        scene_from_text("[[obstacle]\nname=", "x.toml", "toml")
    with pytest.raises(InputError, match=r"scene missing.toml: file not found"):
        load_scene("missing.toml")


@pytest.mark.parametrize(
    ("fruit", "message"),
    [
        ({"radius": 0.0}, r"fruit\[0\] \(f\)\.radius: expected a radius in m in \(0, 0.25\], got 0.0"),
        ({"radius": 35}, r"\.radius: expected a radius in m in \(0, 0.25\], got 35"),
        ({"approach": [0, 0, 0]}, r"fruit\[0\] \(f\)\.approach: the direction \[0, 0, 0\] has zero length"),
        ({"approach": [1, 0]}, r"\.approach: expected a direction \[x, y, z\] of 3 finite numbers, got \[1, 0\]"),
        ({"colour": "red"}, r"unknown key\(s\) colour \(allowed: approach, name, position, radius\)"),
    ],
)
def test_fruit_radius_and_approach_are_checked(fruit, message):
    with pytest.raises(InputError, match=message):
        parse_scene({"fruit": [{"name": "f", "position": [0.5, 0, 0.2], **fruit}]})


def test_fruit_approach_is_normalised_and_drop_defaults_to_pointing_down():
    s = parse_scene(
        {"fruit": [{"name": "f", "position": [0.5, 0, 0.2], "approach": [2, 0, 0]}], "drop": {"position": [0, -0.4, 0]}}
    )
    assert s.fruits[0].approach == (1.0, 0.0, 0.0)
    assert s.drop.position_m == (0.0, -0.4, 0.0) and s.drop.approach == (0.0, 0.0, -1.0)


@pytest.mark.parametrize(
    ("drop", "message"),
    [
        ({}, r"scene\.drop: missing key 'position'"),
        ({"position": [0, 0, 0], "height": 1}, r"scene\.drop: unknown key\(s\) height \(allowed: approach, position\)"),
        ({"position": [0, 0, 400]}, r"scene\.drop\.position: 400 is beyond 20.0 m"),
        ([0, 0, 0], r"scene\.drop: expected a table with position"),
    ],
)
def test_bad_drop_tables_name_the_field(drop, message):
    with pytest.raises(InputError, match=message):
        parse_scene({"drop": drop})


STAKE = {"name": "stake", "polygon": [[0.6, 0.3, -0.4], [0.62, 0.3, -0.4], [0.61, 0.32, -0.4]], "sweep": [0.05, 0, 1.2]}


def test_an_extrusion_turns_counter_clockwise_about_its_sweep_and_round_trips():
    """Given clockwise about its sweep, the polygon is turned; the scene's dict reads back the same;
    the solid's planes hold its vertices and face outward (the centroid inside every one)."""
    from daemon.core.swept import swept_planes

    s = parse_scene({"extrusion": [{**STAKE, "polygon": STAKE["polygon"][::-1]}]})
    e = s.extrusions[0]
    assert e.polygon_m == tuple(tuple(v) for v in STAKE["polygon"]) and e.sweep_m == (0.05, 0.0, 1.2)
    down = parse_scene({"extrusion": [{**STAKE, "sweep": [0.0, 0.0, -0.1]}]}).extrusions[0]
    assert down.polygon_m == tuple(tuple(v) for v in STAKE["polygon"][::-1])  # counter-clockwise seen from below
    assert s.obstacle_names == ("stake",) and s.solids == (e,)
    assert parse_scene(json.loads(json.dumps(s.to_dict()))).extrusions == s.extrusions
    planes = swept_planes(e.ring_m(), e.sweep_vector_m())
    verts = e.vertices_m()
    assert np.all(verts @ planes[:, :3].T - planes[:, 3] <= 1e-12)
    assert np.all(verts.mean(axis=0) @ planes[:, :3].T - planes[:, 3] < -1e-3)


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"polygon": [[0.6, 0.3, -0.4], [0.62, 0.3, -0.4], [0.62, 0.32, -0.4], [0.6, 0.32, -0.39]]},
            r"extrusion\[0\] \(stake\)\.polygon\[\d\]: \[[-0-9., ]+\] is \d\.\d{3} mm off the polygon's plane "
            r"\(at most 0\.01 mm\)",
        ),
        (
            {"sweep": [0.05, 0.0, 0.0]},
            r"\(stake\)\.sweep: \[0\.05, 0\.0, 0\.0\] crosses the polygon's plane by 0\.000 mm",
        ),
        (
            {"polygon": [[0.6, 0.3, 0.0], [0.7, 0.3, 0.0], [0.65, 0.31, 0.0], [0.7, 0.4, 0.0], [0.6, 0.4, 0.0]]},
            r"\(stake\)\.polygon: vertex \[0\.65, 0\.31, 0\.0\] is reflex",
        ),
        ({"polygon": [[0.6, 0.3, 0.0], [0.7, 0.3, 0.0]]}, r"\(stake\)\.polygon: a polygon needs at least 3 vertices"),
        ({"polygon": [[0.6, 0.3], [0.7, 0.3], [0.7, 0.4]]}, r"\(stake\)\.polygon\[0\]: expected 3 finite numbers"),
        ({"z": [0, 1]}, r"\(stake\): unknown key\(s\) z \(allowed: name, polygon, sweep\)"),
    ],
)
def test_bad_extrusions_name_the_item_and_field(change, message):
    with pytest.raises(InputError, match=message):
        parse_scene({"extrusion": [{**STAKE, **change}]})


def test_a_generated_plants_extrusions_are_drawn_on_their_own_faces():
    """Foxglove's scene (the records and the live view) draws each extrusion of a generated plant
    as 4n - 4 triangles, every corner on the solid's boundary: inside every plane, on one of them."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from daemon.core.plantgen import tomato_plant
    from daemon.core.swept import swept_planes
    from daemon.runtime.foxglove_msgs import scene_update
    from mk2spec.robot import default_profile

    plant = tomato_plant(2, (0.62, 0.0))
    update = SceneUpdate.FromString(scene_update(plant.true_scene(), default_profile(), 0).encode())
    ids = {e.id: e for e in update.entities}
    assert len(plant.parts) > 10 and {f"plant/{p.name}" for p in plant.parts} <= set(ids)
    for part in plant.parts:
        pts = np.array([[v.x, v.y, v.z] for v in ids[f"plant/{part.name}"].triangles[0].points])
        assert len(pts) == 3 * (4 * len(part.polygon_m) - 4)
        planes = swept_planes(part.ring_m(), part.sweep_vector_m())
        side = pts @ planes[:, :3].T - planes[:, 3]
        assert side.max() < 1e-12 and np.all(np.abs(side).min(axis=1) < 1e-12)
