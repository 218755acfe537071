"""``swabsim bench``: every benchmark row, measured side by side in one run."""

from __future__ import annotations

import json
import sys

from ..bench import run_benchmarks

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (ratios measured in one run)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--quick", action="store_true", help="reduced version of every row (< 1 min)")
    p.add_argument("--only", action="append", default=None, metavar="NAME", help="run only these rows")
    p.set_defaults(func=_run)


def _run(args) -> int:
    report = run_benchmarks(quick=args.quick, only=args.only, progress=not args.json)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for r in report["results"]:
            goal = r["goal"] if r["goal"] is not None else "-"
            ok = {True: "yes", False: "NO", None: "-"}[r["meets_goal"]]
            print(f"{r['name']:42s} {r['value']:>12.4g} {r['unit']:6s} goal {goal:>8}  met {ok}")
    return 0
