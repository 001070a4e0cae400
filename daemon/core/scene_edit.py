"""`scene.update` (issue #31): a scene's items put (added, or in place of the item of the same
name, whatever its kind) and removed by name, as a vision pipeline sends them: a cloud's next
frame, a fruit found or picked by hand, a stake moved.

The clouds the update leaves alone keep their fields (not built again from their voxels); a
cloud put in place of one of the same name and resolution is that cloud's next frame
(`update_occupancy`: its grid kept, the field lowered where voxels became occupied, ~3 ms for a
leaf pushed, a build when a point falls outside the grid). Every other check is parse_scene's.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from daemon.core.occupancy import occupancy_from_points, update_occupancy
from daemon.core.scene import Scene, cloud_item_points, parse_scene
from mk2spec.errors import InputError

ITEM_KINDS = ("obstacle", "extrusion", "box", "fruit", "cloud")


def edit_scene(scene: Scene, scene_dict: dict, put: Any, remove: Any) -> tuple[Scene, dict, dict[str, list[str]]]:
    """(the new scene, its dict, the names {added, replaced, removed}); InputError naming the
    field for a malformed update, an unknown name to remove, or anything parse_scene refuses."""
    put = {} if put is None else put
    remove = [] if remove is None else remove
    if not isinstance(put, dict) or set(put) - set(ITEM_KINDS):
        extra = sorted(set(put) - set(ITEM_KINDS)) if isinstance(put, dict) else type(put).__name__
        raise InputError(f"scene.update.set: expected lists of items under {', '.join(ITEM_KINDS)}, got {extra}")
    if not isinstance(remove, list) or not all(isinstance(n, str) for n in remove):
        raise InputError(f"scene.update.remove: expected a list of item names, got {remove!r}")
    out = {k: v for k, v in scene_dict.items() if k not in ITEM_KINDS}
    items = {k: list(scene_dict.get(k, [])) for k in ITEM_KINDS}
    kind_of = {item["name"]: k for k in ITEM_KINDS for item in items[k]}
    done: dict[str, list[str]] = {"added": [], "replaced": [], "removed": []}
    for name in remove:
        if name not in kind_of:
            known = ", ".join(sorted(kind_of)) or "none"
            raise InputError(f"scene.update.remove: no item named {name!r} in scene {scene.name!r} (items: {known})")
        kind = kind_of.pop(name)
        items[kind] = [i for i in items[kind] if i["name"] != name]
        done["removed"].append(name)
    replaced_clouds: dict[int, str] = {}  # id(item) -> the cloud it replaces
    for kind, new in put.items():
        if not isinstance(new, list):
            raise InputError(f"scene.update.set.{kind}: expected a list of items, got {type(new).__name__}")
        for i, item in enumerate(new):
            name = item.get("name") if isinstance(item, dict) else None
            if not isinstance(name, str):
                raise InputError(f"scene.update.set.{kind}[{i}]: expected an item with a 'name', got {item!r}")
            if name in kind_of:
                old = kind_of[name]
                items[old] = [x for x in items[old] if x["name"] != name]
                done["replaced"].append(name)
                if old == kind == "cloud":
                    replaced_clouds[id(item)] = name
            else:
                done["added"].append(name)
            kind_of[name] = kind
            items[kind].append(item)
    out.update({k: v for k, v in items.items() if v})
    kept = {id(item): item["name"] for item in scene_dict.get("cloud", [])}
    fields = {c.name: c for c in scene.clouds}

    def build(item: dict, label: str, source: str):
        if id(item) in kept and kept[id(item)] in fields:
            return fields[kept[id(item)]]
        points, resolution = cloud_item_points(item, label, source)
        old = fields.get(replaced_clouds.get(id(item), ""))
        if old is not None and old.resolution_m == resolution:
            return replace(update_occupancy(old, points), name=item["name"])
        return replace(occupancy_from_points(points, resolution, label), name=item["name"])

    return parse_scene(out, "scene.update", files=False, cloud_builder=build), out, done
