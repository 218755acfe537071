"""Study benchmark rows: a 4000-sample force sweep, one COBYLA optimisation, one 80 x 80 contour and
the peak memory of the three, measured side by side in one run.

All rows run on the default phantom when it is installed (else the analytic bent tube; the row's
``anatomy`` key says which) with the default engine options (31 nodes, dt 1e-3 s, 7 s time limit).
The sweep and the contour run on a Dask LocalCluster of ``SWABSIM_WORKERS`` (default: the core count)
single-threaded worker processes, started once for the rows and not timed; the optimisation (a
sequential method) runs in-process. Each row reports, besides its wall time, ``single_simulation_s``
(one ``simulate`` of the centre line at 0.08 N in this process, warm, median of 3) and
``ratio_to_single_simulation`` = row time / that. ``--quick`` runs 64 samples, 10 evaluations and an
8 x 8 contour.

Peak memory is the largest total resident set size of this process and its children (the cluster's
scheduler lives in this process; its workers are children), sampled every 0.1 s while the study rows
run.
"""

from __future__ import annotations

import atexit
import logging
import os
import statistics
import threading
import time
from typing import ClassVar

import numpy as np
import psutil
from distributed import Client, LocalCluster

from ..anatomy import get_anatomy, list_anatomies
from ..physics import ContactParams, simulate, simulate_batch
from ..settings import get_settings
from ..studies.optimize import optimize
from ..studies.parallel import engine_options, setup
from ..studies.params import EngineOptions
from ..studies.perturb import perturb
from ..studies.sweep import sample_lines, sweep
from . import row

__all__ = ["contour_80x80_s", "optimize_s", "study_peak_memory_GB", "sweep_4000_s", "sweep_4000_stall_s"]


class _State:
    anatomy: str | None = None
    single_s: ClassVar[dict] = {}
    cluster = None
    client = None
    cluster_start_s: float | None = None
    sampler: _Sampler | None = None
    optimum: tuple | None = None
    ran: ClassVar[set] = set()


class _Sampler:
    """Peak RSS (bytes) of this process plus all its descendants."""

    def __init__(self, every: float = 0.1):
        self._proc = psutil.Process()
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every,), daemon=True, name="bench-rss")
        self._thread.start()

    def sample(self) -> int:
        total = 0
        for p in [self._proc, *self._proc.children(recursive=True)]:
            try:
                total += p.memory_info().rss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        self.peak = max(self.peak, total)
        return total

    def _run(self, every):
        while not self._stop.wait(every):
            self.sample()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)


def _anatomy() -> str:
    if _State.anatomy is None:
        _State.anatomy = "phantom" if "phantom" in list_anatomies() else "bent_tube"
    return _State.anatomy


def _start() -> None:
    if _State.sampler is None:
        _State.sampler = _Sampler()


def _client():
    if _State.client is None:
        n = get_settings().workers or os.cpu_count() or 1
        t0 = time.perf_counter()
        for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.core"):
            logging.getLogger(name).setLevel(logging.WARNING)
        _State.cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            scheduler_kwargs={"dashboard": False},
            silence_logs=logging.WARNING,
        )
        _State.client = Client(_State.cluster)
        # warm every worker (imports, anatomy, field, propagator, compiled kernels) outside the timings
        sweep(anatomy=_anatomy(), samples=2 * n, seed=99, client=_State.client, chunk=1)
        _State.cluster_start_s = time.perf_counter() - t0
        atexit.register(_close)
    return _State.client


def _close() -> None:
    if _State.client is not None:
        _State.client.close()
        _State.cluster.close()
        _State.client = _State.cluster = None


def _single() -> float:
    """Warm wall time of one simulate() on the centre line at 0.08 N (median of 3)."""
    name = _anatomy()
    if name not in _State.single_s:
        opts = engine_options(EngineOptions(anatomy=name))
        anatomy, field, target, swab, contact = setup(opts)
        s, e = anatomy.nostril.center, anatomy.target_ellipse.center
        times = []
        for _ in range(4):
            t0 = time.perf_counter()
            simulate(s, e, 0.08, field=field, target=target, swab=swab, contact=contact, record_trace=False)
            times.append(time.perf_counter() - t0)
        _State.single_s[name] = statistics.median(times[1:])
    return _State.single_s[name]


def _report(wall: float, n_sims: int, **extra) -> dict:
    single = _single()
    return {
        "value": wall,
        "anatomy": _anatomy(),
        "single_simulation_s": single,
        "ratio_to_single_simulation": wall / single,
        "simulations": n_sims,
        "per_simulation_s": wall / max(n_sims, 1),
        **extra,
    }


def _sweep_row(quick: bool, progress, **fields) -> dict:
    """The 4000-line phantom sweep (64 with --quick, seed 0) on the bench's cluster; ``fields`` are
    extra SweepParams (``sweep_4000_stall_s``: the stall stop)."""
    _start()
    client = _client()
    n = 64 if quick else 4000
    t0 = time.perf_counter()
    res = sweep(anatomy=_anatomy(), samples=n, seed=0, client=client, progress=progress, **fields)
    wall = time.perf_counter() - t0
    _State.ran.add("sweep")
    js = res.to_json()
    return _report(
        wall,
        n,
        workers=len(client.scheduler_info()["workers"]),
        success_rate=js["success_rate"],
        force_at_90pct_plateau_N=js["force_at_90pct_plateau_N"],
        engine_time_s=js["engine_time_s"],
        stalled=js["stalled"],
        cluster_start_s=_State.cluster_start_s,
    )


@row("sweep_4000_s", "s", goal=40.0)
def sweep_4000_s(quick: bool, progress=None) -> dict:
    return _sweep_row(quick, progress)


@row("sweep_4000_stall_s", "s", goal=40.0)
def sweep_4000_stall_s(quick: bool, progress=None) -> dict:
    """The sweep of ``sweep_4000_s`` with the stall stop at 1 s (``--stall-time 1``), on the same
    cluster in the same run: the same success rate (bench row ``stall_stop_identity`` checks every
    line), its wall time beside the default's."""
    return _sweep_row(quick, progress, stall_time=1.0)


@row("optimize_s", "s", goal=30.0)
def optimize_s(quick: bool, progress=None) -> dict:
    _start()
    _single()  # warm this process's engine outside the timing
    t0 = time.perf_counter()
    res = optimize(
        anatomy=_anatomy(),
        force=0.08,
        starts=1,
        seed=0,
        max_evaluations=10 if quick else 300,
        progress=progress,
    )
    wall = time.perf_counter() - t0
    _State.ran.add("optimize")
    best = res.best
    _State.optimum = (best.best.start, best.best.end)
    run = res.runs[0]
    return _report(
        wall,
        res.evaluations,
        status=run.status.value,
        objective=best.best.objective,
        reached=best.best.reached,
        pitch_deg=best.clinical["pitch_deg"],
        yaw_deg=best.clinical["yaw_deg"],
        offset_mm=best.clinical["offset_mm"],
    )


@row("contour_80x80_s", "s", goal=60.0)
def contour_80x80_s(quick: bool, progress=None) -> dict:
    _start()
    client = _client()
    if _State.optimum is not None:
        center = {"start": tuple(_State.optimum[0]), "end": tuple(_State.optimum[1])}
        center_from = "optimize_s"
    else:
        a = get_anatomy(_anatomy())
        center = {"start": tuple(a.nostril.center), "end": tuple(a.target_ellipse.center)}
        center_from = "ellipse centres"
    g = 8 if quick else 80
    t0 = time.perf_counter()
    res = perturb(
        anatomy=_anatomy(),
        force=0.08,
        grid=g,
        modes=["rotate_start"],
        center=center,
        client=client,
        progress=progress,
    )
    wall = time.perf_counter() - t0
    _State.ran.add("contour")
    m = res.to_json()["modes"]["rotate_start"]
    return _report(
        wall,
        g * g + 1,
        center=center_from,
        reached_fraction=m["reached_fraction"],
        max_log10_rise_within_1deg=m["max_log10_rise_within_radius"],
        workers=len(client.scheduler_info()["workers"]),
    )


@row("study_peak_memory_GB", "GB", goal=2.0)
def study_peak_memory_GB(quick: bool, progress=None) -> dict:
    _start()
    measured = sorted(_State.ran)
    if not _State.ran:  # run alone: measure a sweep of the row's size
        sweep_4000_s(quick, progress)
        measured = ["sweep (run for this row)"]
    _State.sampler.sample()
    return {
        "value": _State.sampler.peak / 1e9,
        "anatomy": _anatomy(),
        "rows_measured": measured,
        "processes": "this process + its children (cluster workers)",
    }


def _executed_steps(r) -> int:
    """Row-steps a batch actually ran (a stopped row's carried-on steps not counted)."""
    t = np.where(np.isfinite(r.stopped_at_rest_s), r.stopped_at_rest_s, np.nan)
    if r.stopped_stalled_s is not None:
        t = np.where(np.isfinite(r.stopped_stalled_s), r.stopped_stalled_s, t)
    return int(np.where(np.isnan(t), r.steps, np.round(t / r.dt_s)).sum())


def _identity(
    name: str, n: int, force_max: float, contact, progress, share: tuple[float, float], on=None, off=None,
    swab=None,
) -> dict:  # fmt: skip
    """The sweep's lines on one anatomy run with and without a stop (``on`` and ``off``: the engine's
    options; default the early stop at rest against none), in batches of 256: how many objectives,
    arrivals and arrival times differ, and the row-steps the stop saved."""
    a = get_anatomy(name)
    field, target = a.field(), a.target()
    s, e, f = sample_lines(a, n, 0.001, force_max, 0)
    variants = {
        True: {"early_stop": True} if on is None else on,
        False: {"early_stop": False} if off is None else off,
    }
    out = {}
    for k, stop in enumerate((True, False)):
        res = []
        t0 = time.perf_counter()
        for i in range(0, n, 256):
            res.append(simulate_batch(s[i : i + 256], e[i : i + 256], f[i : i + 256], field=field, target=target,
                                      contact=contact, swab=swab, **variants[stop]))  # fmt: skip
            if progress is not None:
                lo, hi = share
                progress(lo + (hi - lo) * (k + min(i + 256, n) / n) / 2)
        out[stop] = (
            np.concatenate([r.objective for r in res]),
            np.concatenate([r.reached for r in res]),
            np.concatenate([r.time_to_reach_s for r in res]),
            sum(_executed_steps(r) for r in res),
            time.perf_counter() - t0,
        )
    (o1, r1, t1, run1, w1), (o0, r0, t0_, full0, w0) = out[True], out[False]
    return {
        "lines": n,
        "objective_differs": int((o1 != o0).sum()),
        "reached_differs": int((r1 != r0).sum()),
        "time_to_reach_differs": int((~((t1 == t0_) | (np.isnan(t1) & np.isnan(t0_)))).sum()),
        "reached": int(r0.sum()),
        "row_steps_run_with_early_stop": run1,
        "row_steps_full": full0,
        "row_steps_saved_fraction": 1.0 - run1 / max(full0, 1),
        "wall_s_with_early_stop": w1,
        "wall_s_without": w0,
        "wall_ratio": w1 / max(w0, 1e-9),
    }


@row("early_stop_identity", "differences", goal=0.0)
def early_stop_identity(quick: bool, progress=None) -> dict:
    """Issue 13: the early stop at rest must not change a result. The sweep's 4000 phantom lines
    (200 with --quick) and 400 lines on the CBCT case `real1` when it is imported (both tissue presets;
    40 with --quick), each run with and without the early stop: differing objectives, arrivals and
    arrival times (value: their total), and the row-steps saved."""
    cases = [("phantom", 200 if quick else 4000, 0.2, "paper")]
    if "real1" in list_anatomies():
        cases += [("real1", 40 if quick else 400, 1.0, t) for t in ("paper", "mucosa")]
    rows = {}
    for i, (name, n, fmax, law) in enumerate(cases):
        rows[f"{name}/{law}"] = _identity(name, n, fmax, ContactParams.preset(law), progress,
                                          (i / len(cases), (i + 1) / len(cases)))  # fmt: skip
    total = sum(
        r["objective_differs"] + r["reached_differs"] + r["time_to_reach_differs"] for r in rows.values()
    )
    return {"value": total, "cases": rows}


@row("stall_stop_identity", "differences", goal=0.0)
def stall_stop_identity(quick: bool, progress=None) -> dict:
    """The stall stop (``stall_time`` 1 s) against the default (the rest stop only), side by side: the
    sweep's 4000 phantom lines (200 with --quick) and, when `real1` is imported, 400 lines on it with
    the mucosa preset and a 1 mm shaft (where lines reach; 40 with --quick): differing objectives,
    arrivals and arrival times (value: their total), the row-steps each ran and the wall-time ratio."""
    from ..physics import SwabParams

    cases = [("phantom", 200 if quick else 4000, 0.2, "paper", None)]
    if "real1" in list_anatomies():
        cases.append(("real1", 40 if quick else 400, 1.0, "mucosa", SwabParams(radius=0.0005)))
    rows = {}
    for i, (name, n, fmax, law, swab) in enumerate(cases):
        rows[f"{name}/{law}"] = _identity(
            name, n, fmax, ContactParams.preset(law), progress, (i / len(cases), (i + 1) / len(cases)),
            on={"stall_time": 1.0}, off={}, swab=swab,
        )  # fmt: skip
    total = sum(
        r["objective_differs"] + r["reached_differs"] + r["time_to_reach_differs"] for r in rows.values()
    )
    return {"value": total, "stall_time_s": 1.0, "cases": rows}
