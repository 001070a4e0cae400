"""What pickctl's verbs share to read their arguments."""

from __future__ import annotations

import math

from mk2spec.errors import InputError


def floats(text: str, n: int | None, option: str) -> list[float]:
    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(values) != n:
        raise InputError(f"{option}: expected {n} values, got {len(values)} ({text!r})")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{option}: values must be finite, got {text!r}")
    return values
