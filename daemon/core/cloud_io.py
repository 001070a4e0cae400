"""Point clouds from files: N x 3 metres (x, y, z) from `.npy`, `.ply` (ascii or binary, the
vertex element's x, y, z) or `.pcd` (ascii or binary, the x, y, z fields). Other properties are
read past and dropped; every error names the file and what is wrong with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mk2spec.errors import InputError

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("U", 1): "u1"}
_PCD_TYPES |= {("U", 2): "u2", ("U", 4): "u4"}


def read_cloud(path: str | Path) -> np.ndarray:
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"cloud {path}: file not found") from None
    except OSError as exc:
        raise InputError(f"cloud {path}: cannot read: {exc.strerror}") from None
    try:
        if suffix == ".npy":
            pts = np.load(path, allow_pickle=False)
        elif suffix == ".ply":
            pts = _ply(raw)
        elif suffix == ".pcd":
            pts = _pcd(raw)
        else:
            raise InputError(f"cloud {path}: unknown format {suffix!r} (.npy, .ply or .pcd)")
    except (ValueError, KeyError, IndexError) as exc:
        raise InputError(f"cloud {path}: not a readable {suffix[1:]} file: {exc}") from None
    pts = np.asarray(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"cloud {path}: expected N x 3 points, got shape {pts.shape}")
    return pts.astype(float)


def _header(raw: bytes, end: bytes) -> tuple[list[str], int]:
    i = raw.find(end)
    if i < 0:
        raise ValueError(f"no {end.decode().strip()!r} line")
    j = raw.index(b"\n", i) + 1
    return raw[:j].decode("ascii", "replace").splitlines(), j


def _ply(raw: bytes) -> np.ndarray:
    lines, body = _header(raw, b"end_header")
    if not lines or lines[0].strip() != "ply":
        raise ValueError("no 'ply' magic")
    fmt, elements = None, []  # elements: [name, count, [(prop, dtype)]]
    for line in lines[1:]:
        w = line.split()
        if not w:
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            elements.append([w[1], int(w[2]), []])
        elif w[0] == "property":
            if w[1] == "list":
                raise ValueError(f"a list property ({w[-1]}) before the vertices' end is not read")
            elements[-1][2].append((w[2], _PLY_TYPES[w[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"format {fmt!r}")
    for name, count, props in elements:
        if name == "vertex":
            break
        if fmt != "ascii":
            body += count * sum(np.dtype(t).itemsize for _, t in props)
    else:
        raise ValueError("no vertex element")
    names = [p for p, _ in props]
    if fmt == "ascii":
        text = raw[body:].decode("ascii").split("\n")
        skip = sum(c for n, c, _ in elements[: elements.index([name, count, props])])
        rows = np.array([r.split()[: len(names)] for r in text[skip : skip + count]], dtype=float)
        return rows[:, [names.index(a) for a in "xyz"]]
    order = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(p, order + t) for p, t in props])
    rows = np.frombuffer(raw, dtype=dt, count=count, offset=body)
    return np.column_stack([rows[a] for a in "xyz"])


def _pcd(raw: bytes) -> np.ndarray:
    lines, body = _header(raw, b"DATA")
    head = {w[0].upper(): w[1:] for w in (line.split() for line in lines) if w and not w[0].startswith("#")}
    fields, sizes, types = head["FIELDS"], [int(s) for s in head["SIZE"]], head["TYPE"]
    counts = [int(c) for c in head.get("COUNT", ["1"] * len(fields))]
    n, data = int(head["POINTS"][0]), head["DATA"][0]
    if data == "ascii":
        rows = np.array([r.split() for r in raw[body:].decode("ascii").split("\n")[:n] if r.strip()], dtype=float)
        cols = np.cumsum([0, *counts])
        return rows[:, [cols[fields.index(a)] for a in "xyz"]]
    if data != "binary":
        raise ValueError(f"DATA {data!r} (ascii or binary)")
    dt = np.dtype([(f, _PCD_TYPES[(t, s)], (c,)) for f, s, t, c in zip(fields, sizes, types, counts, strict=True)])
    rows = np.frombuffer(raw, dtype=dt, count=n, offset=body)
    return np.column_stack([rows[a][:, 0] for a in "xyz"])
