"""The reliability campaign's command line; the campaign itself (its faults, invariants and
table) is tests/support/soak.py, which the tests' short soak runs too.

    python -m bench.soak [--picks 1000] [--mode sim|program|both] [--seed 0] [--fault-every 6] [--write-docs]
"""

from __future__ import annotations

import argparse
import json

from tests.support import soak as campaign
from tests.support.soak import FAULTS, run, table


def main() -> int:
    ap = argparse.ArgumentParser(description=campaign.__doc__.splitlines()[0])
    ap.add_argument("--picks", type=int, default=1000)
    ap.add_argument("--mode", choices=("sim", "program", "both"), default="both")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fault-every", type=int, default=6)
    ap.add_argument("--only", nargs="+", default=(), metavar="KIND", help="inject only these kinds of fault")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    modes = ("sim", "program") if args.mode == "both" else (args.mode,)
    for kind in args.only:
        if not any(kind in FAULTS[m] for m in modes):
            known = ", ".join(sorted(set().union(*FAULTS.values())))
            ap.error(f"--only {kind}: not a fault of mode {args.mode} (known: {known})")
    results = [
        run(args.picks, m, args.seed, args.fault_every, kinds=[k for k in args.only if k in FAULTS[m]]) for m in modes
    ]
    if args.json:
        print(json.dumps(results, indent=1))
    lines = []
    for r in results:
        lines += [*table(r), ""]
    if args.write_docs:
        from bench.docs import DOC, publish

        publish(
            f"soak-{args.mode}",
            f"python -m bench.soak --picks {args.picks} --mode {args.mode} --seed {args.seed} --write-docs",
            "\n".join(lines),
            True,
            doc=DOC.parent / "reliability.md",
        )
    elif not args.json:
        print("\n".join(lines))
    return 0 if all(not r["violations"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
