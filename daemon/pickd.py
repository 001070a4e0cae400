"""pickd: the real-time daemon (execution issue). Until it lands, this entry point says so."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("pickd: the execution daemon is not built yet; plan motions with 'pickctl plan'", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
