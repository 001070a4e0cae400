"""Record retention: delete MCAP records older than keep_days, then the oldest beyond max_files."""

from __future__ import annotations

import time
from pathlib import Path


def prune_records(directory: Path, keep_days: float, max_files: int, now_s: float | None = None) -> list[Path]:
    """Delete what is beyond the retention; returns the deleted files."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    now_s = time.time() if now_s is None else now_s
    files = sorted(directory.glob("*.mcap"), key=lambda p: p.stat().st_mtime)
    doomed = [p for p in files if now_s - p.stat().st_mtime > keep_days * 86400.0]
    kept = [p for p in files if p not in doomed]
    if len(kept) > max_files:
        doomed += kept[: len(kept) - max_files]
    deleted = []
    for p in doomed:
        try:
            p.unlink()
            deleted.append(p)
        except FileNotFoundError:
            pass
    return deleted
