"""Reading a TOML file with errors that say which file and what is wrong with it."""

from __future__ import annotations

import tomllib
from pathlib import Path

from mk2spec.errors import InputError


def load_toml(path: str | Path, what: str) -> dict:
    """The parsed file; InputError "<what> <path>: file not found / not valid TOML: ..."."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{what} {path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{what} {path}: not valid TOML: {exc}") from None
