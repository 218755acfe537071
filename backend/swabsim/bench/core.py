"""Engine benchmark rows (issues 2 and 13): a single insertion and a batch of 256 against bare
products with Phi, and where a row-step's time goes.

- ``single_insertion_vs_bare_propagation`` (goal 3): a 7 s phantom insertion in contact, against as
  many bare one-row BLAS products ``z @ Phi.T``. The engine's product has no modes (physics/_product.py);
  the extra keys ``ratio_if_product_mode_0/1/2`` give the ratio that the former BLAS-chunk products
  (``product_mode`` 0: compiled row by row, 1: BLAS products of 2 rows, 2: of 2-8 rows) would have
  given here: the run's time with the planes product's share replaced by theirs, all measured
  side by side in this run.
- ``batched_vs_single_per_insertion`` (goal 0.1): per row-step, a batch of 256 over single runs.
- ``row_step_us_vs_bare_product`` (goal 3): a row-step in that batch of 256 over a row of a bare
  batched BLAS product ``Z @ Phi.T`` (256 rows).
- ``row_step_profile_us`` (no goal): where a row-step's time goes, in a batch of 256 (and, in the
  extra keys ``single_*``, for one insertion): the free product, the rest of the first half-step
  (kinematics, energy, query decisions), the field queries, the probe mask and the contact solve
  with the state update, timed around the engine's kernels in its per-step loop (the field seen
  through its Python query, so that each stage is a call), and the former products' costs on the
  same batch (``before_*``: the total with the planes product's share replaced by theirs);
  ``product_vs_blas_by_rows``: the planes product and one BLAS product with Phi over 1-256 rows.

``--quick``: 1 s insertions, a batch of 32.
"""

from __future__ import annotations

import importlib
import time

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from ..anatomy import get_anatomy, list_anatomies
from ..physics import SwabParams, engine, simulate, simulate_batch
from ..physics._product import product
from . import row

__all__ = []

_BATCH: dict = {}  # quick -> the batch run shared by the batch rows


def _case():
    """(anatomy name, anatomy, field, target): the shipped phantom (grid field); the bent tube when
    the phantom is unavailable."""
    name = "phantom" if "phantom" in list_anatomies() else "bent_tube"
    a = get_anatomy(name)
    return name, a, a.field(), a.target()


def _lines(a, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)


def _per_call(func, calls: int, repeats: int = 5) -> float:
    """Seconds per call of func: the best of ``repeats`` runs of ``calls`` calls (a shared machine
    only ever adds time)."""
    func()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            func()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def _state(n_rows: int, n: int) -> np.ndarray:
    # a fixed, well-scaled state (a propagated state decays into subnormal numbers over thousands of
    # steps, which made the same product 2.5x slower: measured)
    return np.random.default_rng(0).standard_normal((n_rows, n))


# -- the engine's product before physics/_product.py (commit 9823f0f), for the comparison only ------


@numba.njit(cache=True)
def _legacy_dot(chunk, PhiT):
    return np.dot(chunk, PhiT)


@numba.njit(cache=True)
def legacy_free_step(Z, PhiT, alive, Zfree, mode):
    """The former free step: mode 0 a compiled row-by-row product, 1 BLAS products of exactly 2 rows,
    2 BLAS products of 8 rows with a 2-8-row tail (chosen at start-up by a probe of BLAS)."""
    B, n2 = Z.shape
    if mode == 0:
        for b in range(B):
            if alive[b]:
                for j in range(n2):
                    Zfree[b, j] = 0.0
                for i in range(n2):
                    zi = Z[b, i]
                    for j in range(n2):
                        Zfree[b, j] = Zfree[b, j] + zi * PhiT[i, j]
        return
    cmax = 2 if mode == 1 else 8
    idx = np.empty(cmax, np.int64)
    chunk = np.zeros((cmax, n2))
    k = 0
    for b in range(B + 1):
        if b < B and alive[b]:
            idx[k] = b
            chunk[k] = Z[b]
            k += 1
        if k == cmax or (b == B and k > 0):
            rows = max(k, 2)
            for r in range(k, rows):
                chunk[r, :] = 0.0
            res = _legacy_dot(chunk[:rows], PhiT)
            for r in range(k):
                Zfree[idx[r]] = res[r]
            k = 0


def _product_costs(eng, n_rows: int, calls: int) -> dict:
    """Seconds per call of the free product over n_rows alive rows: the planes product and the
    former modes 0-2, on the same states, side by side."""
    Z = _state(n_rows, 2 * eng.nq)
    out = np.empty_like(Z)
    alive = np.ones(n_rows, bool)
    costs = {"planes": _per_call(lambda: product(Z, eng.product, alive, out, eng.product_chunk), calls)}
    with _one_blas_thread():
        for mode in (0, 1, 2):
            costs[f"mode_{mode}"] = _per_call(
                lambda m=mode: legacy_free_step(Z, eng.PhiT, alive, out, m), calls
            )
    return costs


def _one_blas_thread():
    return threadpool_limits(limits=1, user_api="blas")


def _contact_line(a, field, target, T: float):
    """A line whose insertion at 0.004 N keeps touching tissue (the tip does not arrive early)."""
    s, e = _lines(a, 64, seed=3)
    for i in range(len(s)):
        r = simulate(
            s[i], e[i], 0.004, field=field, target=target, time_limit=min(T, 1.0), record_trace=False
        )
        if r.contact_steps > 0.5 * r.steps:
            return s[i], e[i]
    return s[0], e[0]


@row("single_insertion_vs_bare_propagation", "ratio", goal=3.0)
def single_vs_bare(quick: bool, progress=None) -> dict:
    name, a, field, target = _case()
    eng = engine(SwabParams(nodes=31))
    T = 1.0 if quick else 7.0
    s, e = _contact_line(a, field, target, T)
    simulate(
        s, e, 0.004, field=field, target=target, time_limit=0.05, early_stop=False, record_trace=False
    )  # warm
    t0 = time.perf_counter()
    r = simulate(
        s,
        e,
        0.004,
        field=field,
        target=target,
        time_limit=T,
        early_stop=False,
        record_trace=False,
        progress=progress,
    )
    sim_s = time.perf_counter() - t0
    z = _state(1, 2 * eng.nq)
    out = np.empty_like(z)
    PhiT = eng.PhiT
    with _one_blas_thread():
        t0 = time.perf_counter()
        for _ in range(r.steps):
            np.dot(z, PhiT, out=out)
        bare_s = time.perf_counter() - t0
    costs = _product_costs(eng, 1, 2000 if not quick else 200)
    # the ratio the former products would have given: this run with the planes product's share
    # replaced by theirs (the rest of the step is the same code)
    extra = {
        f"ratio_if_product_mode_{m}": (sim_s + r.steps * (costs[f"mode_{m}"] - costs["planes"])) / bare_s
        for m in (0, 1, 2)
    }
    return {
        "value": sim_s / bare_s,
        "simulation_s": sim_s,
        "bare_products_s": bare_s,
        "steps": r.steps,
        "contact_steps": r.contact_steps,
        "anatomy": name,
        "us_per_step": 1e6 * sim_s / r.steps,
        "bare_product_us": 1e6 * bare_s / r.steps,
        "product_us": {m: 1e6 * c for m, c in costs.items()},
        "product": "planes (physics/_product.py): no modes, no start-up probe",
        **extra,
    }


def _batch(quick: bool, progress=None) -> dict:
    """The batch of 256 (32 with --quick) 7 s (1 s) phantom insertions, run once for the batch rows."""
    if quick not in _BATCH:
        name, a, field, target = _case()
        B = 32 if quick else 256
        T = 1.0 if quick else 7.0
        s, e = _lines(a, B, seed=11)
        f = np.random.default_rng(12).uniform(0.001, 0.2, B)
        simulate_batch(
            s[:2], e[:2], f[:2], field=field, target=target, time_limit=0.05, early_stop=False
        )  # warm
        t0 = time.perf_counter()
        rb = simulate_batch(
            s, e, f, field=field, target=target, time_limit=T, early_stop=False, progress=progress
        )
        wall = time.perf_counter() - t0
        _BATCH[quick] = {
            "name": name,
            "case": (a, field, target),
            "lines": (s, e, f),
            "T": T,
            "B": B,
            "result": rb,
            "wall_s": wall,
            "us_per_row_step": 1e6 * wall / rb.steps.sum(),
        }
    elif progress is not None:
        progress(1.0)
    return _BATCH[quick]


def _share(progress, lo: float, hi: float):
    return None if progress is None else (lambda f: progress(lo + (hi - lo) * f))


@row("batched_vs_single_per_insertion", "ratio", goal=0.1)
def batched_vs_single(quick: bool, progress=None) -> dict:
    bt = _batch(quick, _share(progress, 0.0, 0.7))
    _, field, target = bt["case"]
    s, e, f = bt["lines"]
    rb, B, T = bt["result"], bt["B"], bt["T"]
    batch_per = bt["wall_s"] / B
    n_single = 8 if quick else 24
    t0 = time.perf_counter()
    worst = 0.0
    for i in range(n_single):
        r = simulate(
            s[i], e[i], f[i], field=field, target=target, time_limit=T, early_stop=False, record_trace=False
        )
        ref = rb.objective[i]
        worst = max(worst, abs(r.objective - ref) / max(abs(ref), 1e-300))
        if progress is not None:
            progress(0.7 + 0.3 * (i + 1) / n_single)
    single_per = (time.perf_counter() - t0) / n_single
    # compare like with like: the single runs are the batch's first n_single insertions
    batch_steps = rb.steps.mean()
    single_steps = rb.steps[:n_single].mean()
    ratio = (batch_per / batch_steps) / (single_per / single_steps)
    # the batch shares only the interpreter and per-step overheads: every row still needs its own
    # kinematics, queries and contact solve, so the ratio is bounded below by their share of a
    # single step
    return {
        "value": ratio,
        "batch_size": B,
        "batch_per_insertion_s": batch_per,
        "single_per_insertion_s": single_per,
        "per_step_normalised": True,
        "max_rel_diff_single_vs_batched": worst,
        "anatomy": bt["name"],
        "batch_us_per_row_step": 1e6 * batch_per / batch_steps,
        "single_us_per_step": 1e6 * single_per / single_steps,
    }


@row("row_step_us_vs_bare_product", "ratio", goal=3.0)
def row_step_vs_bare_product(quick: bool, progress=None) -> dict:
    bt = _batch(quick, progress)
    eng = engine()
    B = bt["B"]
    Z = _state(B, 2 * eng.nq)
    out = np.empty_like(Z)
    with _one_blas_thread():
        bare = _per_call(lambda: np.dot(Z, eng.PhiT, out=out), 50 if not quick else 20)
    costs = _product_costs(eng, B, 20 if not quick else 10)
    bare_us = 1e6 * bare / B
    return {
        "value": bt["us_per_row_step"] / bare_us,
        "row_step_us": bt["us_per_row_step"],
        "bare_product_us_per_row": bare_us,
        "batch_size": B,
        "row_steps": int(bt["result"].steps.sum()),
        "anatomy": bt["name"],
        "product_us_per_row": {m: 1e6 * c / B for m, c in costs.items()},
    }


class _Timed:
    """A field seen through its Python query only, the time spent in it summed."""

    def __init__(self, field, acc: dict):
        self._field = field
        self._acc = acc

    def query(self, points):
        t0 = time.perf_counter()
        try:
            return self._field.query(points)
        finally:
            self._acc["queries"] += time.perf_counter() - t0


def _profile(eng, starts, ends, forces, field, target, T: float, progress=None) -> dict:
    """Seconds per row-step by stage, timed around the engine's kernels in its per-step loop."""
    sim_mod = importlib.import_module("swabsim.physics.simulate")  # the module (the package's
    # ``simulate`` is the function)

    acc = {"first_half": 0.0, "queries": 0.0, "probe_mask": 0.0, "contact_and_update": 0.0}
    stages = {"step_pre": "first_half", "probe_mask": "probe_mask", "step_post": "contact_and_update"}
    saved = {}

    def timed(func, key):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return func(*args, **kwargs)
            finally:
                acc[key] += time.perf_counter() - t0

        return wrapper

    for fname, key in stages.items():
        if hasattr(sim_mod, fname):
            saved[fname] = getattr(sim_mod, fname)
            setattr(sim_mod, fname, timed(saved[fname], key))
    try:
        eng.run(
            starts[:1], ends[:1], forces[:1], _Timed(field, acc), target, time_limit=0.05, early_stop=False
        )  # warm
        for k in acc:
            acc[k] = 0.0
        t0 = time.perf_counter()
        r = eng.run(
            starts,
            ends,
            forces,
            _Timed(field, acc),
            target,
            time_limit=T,
            early_stop=False,
            progress=progress,
        )
        total = time.perf_counter() - t0
    finally:
        for fname, func in saved.items():
            setattr(sim_mod, fname, func)
    row_steps = int(r.steps.sum())
    out = {k: v / row_steps for k, v in acc.items()}
    out["total"] = total / row_steps
    out["loop_overhead"] = out["total"] - sum(acc.values()) / row_steps
    out["row_steps"] = row_steps
    out["steps"] = int(r.steps.max())
    return out


@row("row_step_profile_us", "us", goal=None)
def row_step_profile(quick: bool, progress=None) -> dict:
    eng = engine()
    name, a, field, target = _case()
    B = 32 if quick else 256
    T = 0.5 if quick else 2.0
    s, e = _lines(a, B, seed=11)
    f = np.random.default_rng(12).uniform(0.001, 0.2, B)
    batch = _profile(eng, s, e, f, field, target, T, _share(progress, 0.0, 0.6))
    s1, e1 = _contact_line(a, field, target, T)
    single = _profile(
        eng, s1[None], e1[None], np.array([0.004]), field, target, T, _share(progress, 0.6, 0.9)
    )
    costs_b = _product_costs(eng, B, 10)
    costs_1 = _product_costs(eng, 1, 1000)
    # the planes product against one BLAS product with Phi over the same rows (dense, FMA kernels)
    vs_blas = {}
    with _one_blas_thread():
        for n_rows in (1, 2, 4, 8, 16, 32, 64, 256):
            Z = _state(n_rows, 2 * eng.nq)
            out = np.empty_like(Z)
            alive = np.ones(n_rows, bool)
            calls = max(4, 512 // n_rows)
            ours = _per_call(
                lambda Z=Z, a=alive, o=out: product(Z, eng.product, a, o, eng.product_chunk), calls
            )
            blas = _per_call(lambda Z=Z, o=out: np.dot(Z, eng.PhiT, out=o), calls)
            vs_blas[str(n_rows)] = {
                "planes_us_per_row": 1e6 * ours / n_rows,
                "blas_us_per_row": 1e6 * blas / n_rows,
            }
    if progress is not None:
        progress(1.0)

    def report(p: dict, costs: dict, rows: int, prefix: str) -> dict:
        us = {k: 1e6 * v for k, v in p.items() if k not in ("row_steps", "steps")}
        prod = 1e6 * costs["planes"] / rows
        d = {
            f"{prefix}total_us": us["total"],
            f"{prefix}product_us": prod,
            f"{prefix}kinematics_energy_query_decisions_us": us["first_half"] - prod,
            f"{prefix}queries_us": us["queries"],
            f"{prefix}probe_mask_us": us["probe_mask"],
            f"{prefix}contact_and_update_us": us["contact_and_update"],
            f"{prefix}loop_overhead_us": us["loop_overhead"],
            f"{prefix}row_steps": p["row_steps"],
        }
        for m in (0, 1, 2):
            old = 1e6 * costs[f"mode_{m}"] / rows
            d[f"{prefix}before_product_us_mode_{m}"] = old
            d[f"{prefix}before_total_us_mode_{m}"] = us["total"] - prod + old
        return d

    return {
        "value": 1e6 * batch["total"],
        "anatomy": name,
        "batch_size": B,
        "time_limit_s": T,
        "loop": "the engine's per-step Python loop (the field through its Python query)",
        "product_vs_blas_by_rows": vs_blas,
        **report(batch, costs_b, B, ""),
        **report(single, costs_1, 1, "single_"),
    }
