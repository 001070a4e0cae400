"""Seeded fuzzing of pickd's inputs: hostile control-API request lines and mutated serial lines.
Used by tests/test_fuzz.py and by the reliability campaign (bench/soak.py)."""

from __future__ import annotations

import json
import random

OPS = ("status", "plan", "execute", "stop", "reset", "home", "pick", "scene.set")
WEIRD = [
    None,
    True,
    -1,
    0,
    1e308,
    -1e308,
    float("nan"),
    "",
    "x" * 5000,
    "NaN",
    "tomato-1",
    [],
    [1, 2],
    [0, -90, 90, 90, 0],
    [1e9] * 5,
    ["a"] * 5,
    {},
    {"a": {"b": [None]}},
    "\u0000\u202e",
]
FIELDS = ("to_deg", "to_fruit", "to_xyz", "approach", "roll_deg", "from_deg", "seed", "motion", "plan_id", "fruits")


def hostile_request(rng: random.Random, n: int) -> bytes:
    """One line: a mutation of a valid request, a random object, or bytes that are no JSON."""
    kind = rng.random()
    if kind < 0.08:  # not JSON at all: random bytes, invalid UTF-8, a cut-off object
        choices = [
            bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80))).replace(b"\n", b" "),
            b'{"id": 1, "op": "status"',
            b"[1, 2, 3]",
            b"\xff\xfe\xfd",
            b'"just a string"',
            b"null",
        ]
        return rng.choice(choices) + b"\n"
    req: dict = {"id": rng.choice([n, str(n), n, None, [n], 1.5])}
    if rng.random() < 0.9:
        req["op"] = rng.choice(OPS) if rng.random() < 0.85 else rng.choice(["", "STATUS", "exec", "status;rm", 7])
    for _ in range(rng.randrange(0, 4)):
        req[rng.choice(FIELDS) if rng.random() < 0.8 else f"f{rng.randrange(99)}"] = rng.choice(WEIRD)
    if req.get("op") == "scene.set" and rng.random() < 0.7:
        req["scene"] = rng.choice(WEIRD + [{"obstacle": [{"kind": "box", "size": [1, "a", 3]}]}, {"name": 5}])
    if req.get("op") in ("plan", "execute") and rng.random() < 0.05:  # now and then one that is valid
        req = {"id": n, "op": "plan", "to_fruit": rng.choice(["tomato-1", "tomato-2", "tomato-3"])}
    text = json.dumps(req, allow_nan=True)
    if rng.random() < 0.05:  # a byte flipped in valid JSON
        i = rng.randrange(len(text))
        text = text[:i] + chr(rng.randrange(32, 127)) + text[i + 1 :]
    return text.encode("utf-8", "surrogatepass") + b"\n"


def request_id(line: bytes):
    try:
        obj = json.loads(line)
    except (ValueError, UnicodeDecodeError):
        return None
    if isinstance(obj, dict) and isinstance(obj.get("id"), (int, str)) and not isinstance(obj.get("id"), bool):
        return obj["id"]
    return None


def mutate(rng: random.Random, line: bytes) -> bytes:
    """A flipped bit, a byte dropped, inserted or duplicated, the line cut, or random bytes."""
    if not line or rng.random() < 0.1:
        return bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 90)))
    b = bytearray(line)
    for _ in range(rng.randrange(1, 4)):
        op, i = rng.randrange(5), rng.randrange(len(b)) if b else 0
        if not b:
            break
        if op == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del b[i]
        elif op == 2:
            b.insert(i, rng.randrange(256))
        elif op == 3:
            b[i:i] = b[i : i + rng.randrange(1, 6)]
        else:
            del b[i:]
    return bytes(b)
