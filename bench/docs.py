"""Write a benchmark's markdown section into docs/benchmarks.md, between its markers."""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    import numpy

    pinned = len(os.sched_getaffinity(0))
    return (
        f"{cpu}, {os.cpu_count()} cores ({pinned} used by this run), Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, python-fcl {version('python-fcl')}"
    )


def pin_to_one_core() -> int:
    """Run on the first core this process may use (the targets are per core); returns it."""
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def publish(
    name: str, command: str, markdown: str, write_docs: bool, machine_note: str = "", footer: str = "", doc: Path = DOC
) -> None:
    """Print a benchmark's table; with write_docs, also put it in its section with the command
    that made it and the machine it ran on."""
    print(markdown)
    if write_docs:
        note = f"; {machine_note}" if machine_note else ""
        write_section(name, f"Command: `{command}`\n\nMachine: {machine()}{note}\n\n{markdown}\n{footer}", doc)


def write_section(name: str, markdown: str, doc: Path = DOC) -> None:
    begin, end = f"<!-- bench:{name}:begin -->", f"<!-- bench:{name}:end -->"
    text = doc.read_text() if doc.exists() else "# Benchmarks\n"
    block = f"{begin}\n{markdown.rstrip()}\n{end}"
    if begin in text:
        text = re.sub(re.escape(begin) + r".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.write_text(text)
