"""Benchmark rows. Each area registers its rows with :func:`row`; ``swabsim bench`` runs them all in
one process so that ratios compare measurements taken side by side.

A row function takes ``quick: bool`` and returns the measured value (float) or a dict
``{"value": float, **extra}`` whose extra keys are reported too. A row that runs for more than a few
seconds also takes ``progress``: a callable of the fraction done (0-1), which the runner forwards
to its ``on_progress(row name, fraction)`` (the CLI draws a tqdm bar per row on stderr; rows
without it still get a bar that shows the elapsed time).

The report's ``machine`` block names the CPU (``cpu_model``), its widest SIMD extension (``simd``:
"AVX512F", "AVX2", "AVX", "SSE4_2", "NEON", ...), LLVM's name for it (``llvm_cpu``, what numba
compiles for) and the BLAS library and kernel family, so figures from two machines are never
compared as if they were one.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["ROWS", "row", "run_benchmarks"]

log = logging.getLogger(__name__)

# modules that register rows; imported by run_benchmarks, since each imports row() from this package
_MODULES = ["core", "anatomy", "studies", "service", "tissue", "population", "controllers"]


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
        importlib.import_module(f"{__name__}.{m}")


#: SIMD extensions from the widest down: (name in the report, /proc/cpuinfo flag, LLVM feature)
_SIMD = [
    ("AVX512F", "avx512f", "avx512f"),
    ("AVX2", "avx2", "avx2"),
    ("AVX", "avx", "avx"),
    ("SSE4_2", "sse4_2", "sse4.2"),
    ("SSE2", "sse2", "sse2"),
    ("NEON", "asimd", "neon"),
]


def _cpuinfo(text: str | None = None) -> tuple[str | None, set[str]]:
    """(model name, flags) of the first CPU in /proc/cpuinfo (Linux; or in ``text``), else (None, {})."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None, set()
    model, flags = None, set()
    for line in text.splitlines():
        key, _, val = line.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware") and model is None:
            model = val.strip()
        elif key in ("flags", "features") and not flags:
            flags = set(val.split())
    return model, flags


def simd_level(flags: set[str], llvm_features: set[str] = frozenset()) -> str | None:
    """The widest SIMD extension named by /proc/cpuinfo flags or LLVM's host features."""
    return next((name for name, flag, feat in _SIMD if flag in flags or feat in llvm_features), None)


def _machine() -> dict:
    model, flags = _cpuinfo()
    try:
        import llvmlite.binding as llvm  # on use: the CLI parser imports this package

        llvm_cpu = llvm.get_host_cpu_name()
        feats = {k for k, v in llvm.get_host_cpu_features().items() if v}
    except Exception:
        llvm_cpu, feats = None, set()
    simd = simd_level(flags, feats)
    try:
        from threadpoolctl import threadpool_info  # on use, as llvmlite

        blas = next(
            (
                f"{i['internal_api']} {i['version']} ({i.get('architecture')})"
                for i in threadpool_info()
                if i.get("user_api") == "blas"
            ),
            None,
        )
    except Exception:
        blas = None
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "processor": platform.processor() or platform.machine(),
        "cpu_model": model or platform.processor() or llvm_cpu or platform.machine(),
        "simd": simd,
        "llvm_cpu": llvm_cpu,
        "blas": blas,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def _takes_progress(func: Callable) -> bool:
    return "progress" in inspect.signature(func).parameters


def run_benchmarks(
    quick: bool = False,
    only: list[str] | None = None,
    progress: bool = True,
    on_progress: Callable[[str, float], None] | None = None,
) -> dict:
    """Run the rows (all, or ``only``) in registration order, in this process. ``progress`` logs
    each row's start; ``on_progress(name, fraction)`` is called at each row's start (0) and end (1)
    and in between from the rows that report their progress."""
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
        kwargs = {}
        if on_progress is not None:
            on_progress(name, 0.0)
            if _takes_progress(r.func):
                kwargs["progress"] = lambda f, _n=name: on_progress(_n, f)
        out = r.func(quick, **kwargs)
        if on_progress is not None:
            on_progress(name, 1.0)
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
