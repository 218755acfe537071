"""``swabsim bench``: every benchmark row, measured side by side in one run."""

from __future__ import annotations

import json
import sys
import threading

from tqdm import tqdm

from ..bench import run_benchmarks

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (ratios measured in one run)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--quick", action="store_true", help="reduced version of every row (< 1 min)")
    p.add_argument(
        "--only",
        action="append",
        default=None,
        metavar="NAME",
        help="run only these rows (repeat, or a comma list)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.set_defaults(func=_run)


class _Bars:
    """One tqdm bar per row on stderr: the fraction the row reports (if it does), and the elapsed
    time redrawn every second (so a long row without progress reports is never silent)."""

    def __init__(self, every: float = 1.0):
        self._bar = None
        self._name = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, args=(every,), daemon=True, name="bench-bars")
        self._thread.start()

    def __call__(self, name: str, fraction: float) -> None:
        with self._lock:
            if name != self._name:
                if self._bar is not None:
                    self._bar.close()
                self._bar = tqdm(
                    total=1000,
                    desc=name,
                    file=sys.stderr,
                    leave=True,
                    mininterval=0.5,
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}",
                )
                self._name = name
            n = round(1000 * min(max(float(fraction), 0.0), 1.0))
            self._bar.update(max(n - self._bar.n, 0))

    def _tick(self, every: float) -> None:
        while not self._stop.wait(every):
            with self._lock:
                if self._bar is not None:
                    self._bar.refresh()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with self._lock:
            if self._bar is not None:
                self._bar.close()
                self._bar = None


def _run(args) -> int:
    bars = None if args.no_progress else _Bars()
    try:
        only = (
            None if args.only is None else [n.strip() for a in args.only for n in a.split(",") if n.strip()]
        )
        report = run_benchmarks(quick=args.quick, only=only, progress=False, on_progress=bars)
    finally:
        if bars is not None:
            bars.close()
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for r in report["results"]:
            goal = r["goal"] if r["goal"] is not None else "-"
            ok = {True: "yes", False: "NO", None: "-"}[r["meets_goal"]]
            print(f"{r['name']:42s} {r['value']:>12.4g} {r['unit']:6s} goal {goal:>8}  met {ok}")
    return 0
