"""Benchmark rows. Each area registers its rows with :func:`row`; ``swabsim bench`` runs them all in
one process so that ratios compare measurements taken side by side.

A row function takes ``quick: bool`` and returns the measured value (float) or a dict
``{"value": float, **extra}`` whose extra keys are reported too.
"""

from __future__ import annotations

import importlib
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["row", "run_benchmarks", "ROWS"]

log = logging.getLogger(__name__)

# modules that register rows (imported lazily by run_benchmarks)
_MODULES = ["core", "anatomy", "studies", "service"]


@dataclass(frozen=True)
class Row:
    name: str
    unit: str
    goal: float | None
    better: str  # "lower" or "higher"
    func: Callable[[bool], float | dict]


ROWS: dict[str, Row] = {}


def row(name: str, unit: str, goal: float | None, better: str = "lower"):
    def deco(func):
        ROWS[name] = Row(name, unit, goal, better, func)
        return func

    return deco


def _load_all() -> None:
    for m in _MODULES:
        try:
            importlib.import_module(f"{__name__}.{m}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{m}":
                raise


def _machine() -> dict:
    import numpy as np

    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "processor": platform.processor() or platform.machine(),
    }


def run_benchmarks(quick: bool = False, only: list[str] | None = None, progress: bool = True) -> dict:
    _load_all()
    names = [n for n in ROWS if only is None or n in only]
    unknown = set(only or []) - set(ROWS)
    if unknown:
        raise ValueError(f"--only: unknown rows {sorted(unknown)}; known: {sorted(ROWS)}")
    results = []
    for name in names:
        r = ROWS[name]
        t0 = time.perf_counter()
        if progress:
            log.warning("bench: %s ...", name)
        out = r.func(quick)
        extra = dict(out) if isinstance(out, dict) else {"value": out}
        value = float(extra.pop("value"))
        meets = None
        if r.goal is not None:
            meets = value <= r.goal if r.better == "lower" else value >= r.goal
        results.append(
            {
                "name": name,
                "value": value,
                "unit": r.unit,
                "goal": r.goal,
                "meets_goal": meets,
                "quick": quick,
                "bench_wall_s": round(time.perf_counter() - t0, 3),
                **extra,
            }
        )
    return {"results": results, "machine": _machine()}
