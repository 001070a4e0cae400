"""The execution path in rooms a newcomer can hold in their head: no file in daemon/rt, hal or
daemon/runtime over MAX_FILE_LINES lines, no function there over MAX_FUNCTION_LINES. Lists every
one over, and fails, unless it is in EXCEPTIONS with the reason it stays."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60
ROOTS = ("daemon/rt", "hal", "daemon/runtime")
# path (or path::function) -> why it is over, for now. Each is a split still to make (issue #28's
# note says which and why they were left); a new file or function over the limits fails.
EXCEPTIONS: dict[str, str] = {}


def oversized(root: Path) -> list[str]:
    """Every file and function over the limits that is not an exception, and every exception that
    is no longer over them (the list stays true)."""
    found, over = [], set()
    for base in ROOTS:
        for path in sorted((root / base).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            text = path.read_text()
            n = text.count("\n")
            if n > MAX_FILE_LINES:
                over.add(rel)
                if rel not in EXCEPTIONS:
                    found.append(f"{rel}: {n} lines (limit {MAX_FILE_LINES})")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    length = node.end_lineno - node.lineno + 1
                    key = f"{rel}::{node.name}"
                    if length > MAX_FUNCTION_LINES:
                        over.add(key)
                        if key not in EXCEPTIONS:
                            found.append(f"{key}: {length} lines (limit {MAX_FUNCTION_LINES})")
    found += [f"{key}: within the limits now; take it off EXCEPTIONS" for key in sorted(set(EXCEPTIONS) - over)]
    return found


def main() -> int:
    found = oversized(Path(__file__).resolve().parents[1])
    for line in found:
        print(f"check_sizes: {line}", file=sys.stderr)
    if found:
        print(
            f"check_sizes: {len(found)} over the limits (scripts/check_sizes.py says why they matter)", file=sys.stderr
        )
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
