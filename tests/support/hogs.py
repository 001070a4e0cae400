"""CPU hogs: processes that spin at normal priority, a stand-in for the cart's vision system.

    python -m tests.support.hogs N [--seconds S]      # N hogs until killed (or for S seconds)

Used by scripts/stress, bench.loop and the tests under load (`with cpu_hogs(2): ...`).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import subprocess
import sys
import time

SPIN = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"


@contextlib.contextmanager
def cpu_hogs(n: int, seconds: float = 3600.0):
    """n CPU-bound processes at normal priority for the duration of the block (bounded by seconds)."""
    procs = [
        subprocess.Popen([sys.executable, "-c", SPIN.format(s=seconds)], stdin=subprocess.DEVNULL) for _ in range(n)
    ]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int)
    ap.add_argument("--seconds", type=float, default=3600.0)
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with cpu_hogs(args.n, args.seconds) as procs:
        print(f"{args.n} CPU hog(s): pids {' '.join(str(p.pid) for p in procs)}", flush=True)
        end = time.monotonic() + args.seconds
        while time.monotonic() < end and any(p.poll() is None for p in procs):
            time.sleep(0.5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
