"""Engine benchmark rows (issue 2): single insertion vs bare propagation, batched vs single."""

from __future__ import annotations

import time

import numpy as np

from . import row

__all__ = []


def _case():
    """(anatomy name, field, target, start, end): a line on the shipped phantom (grid field) that
    touches tissue; the bent tube when the phantom is unavailable."""
    from ..anatomy import get_anatomy, list_anatomies

    name = "phantom" if "phantom" in list_anatomies() else "bent_tube"
    a = get_anatomy(name)
    return name, a, a.field(), a.target()


def _lines(a, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)


@row("single_insertion_vs_bare_propagation", "ratio", goal=3.0)
def single_vs_bare(quick: bool) -> dict:
    from ..physics import SwabParams, engine, simulate

    name, a, field, target = _case()
    eng = engine(SwabParams(nodes=31))
    # a 7 s insertion that keeps touching tissue: low force, so the tip does not arrive early
    s, e = _lines(a, 64, seed=3)
    T = 1.0 if quick else 7.0
    best = None
    for i in range(len(s)):  # the first sampled line with contact for most of the run
        r = simulate(
            s[i], e[i], 0.004, field=field, target=target, time_limit=min(T, 1.0), record_trace=False
        )
        if r.contact_steps > 0.5 * r.steps:
            best = i
            break
    best = 0 if best is None else best
    simulate(s[best], e[best], 0.004, field=field, target=target, time_limit=0.05, record_trace=False)  # warm
    t0 = time.perf_counter()
    r = simulate(s[best], e[best], 0.004, field=field, target=target, time_limit=T, record_trace=False)
    sim_s = time.perf_counter() - t0
    # the bare products: one fixed, well-scaled state (a propagated state decays into subnormal
    # numbers over thousands of steps, which made the same product 2.5x slower: measured)
    z = np.random.default_rng(0).standard_normal((1, 2 * eng.nq))
    out = np.empty_like(z)
    PhiT = eng.PhiT
    t0 = time.perf_counter()
    for _ in range(r.steps):
        np.dot(z, PhiT, out=out)
    bare_s = time.perf_counter() - t0
    return {
        "value": sim_s / bare_s,
        "simulation_s": sim_s,
        "bare_products_s": bare_s,
        "steps": r.steps,
        "contact_steps": r.contact_steps,
        "anatomy": name,
        "us_per_step": 1e6 * sim_s / r.steps,
    }


@row("batched_vs_single_per_insertion", "ratio", goal=0.1)
def batched_vs_single(quick: bool) -> dict:
    from ..physics import simulate, simulate_batch

    name, a, field, target = _case()
    B = 32 if quick else 256
    T = 1.0 if quick else 7.0
    s, e = _lines(a, B, seed=11)
    f = np.random.default_rng(12).uniform(0.001, 0.2, B)
    simulate_batch(s[:2], e[:2], f[:2], field=field, target=target, time_limit=0.05)  # warm
    t0 = time.perf_counter()
    rb = simulate_batch(s, e, f, field=field, target=target, time_limit=T)
    batch_per = (time.perf_counter() - t0) / B
    n_single = 8 if quick else 24
    t0 = time.perf_counter()
    worst = 0.0
    for i in range(n_single):
        r = simulate(s[i], e[i], f[i], field=field, target=target, time_limit=T, record_trace=False)
        ref = rb.objective[i]
        worst = max(worst, abs(r.objective - ref) / max(abs(ref), 1e-300))
    single_per = (time.perf_counter() - t0) / n_single
    # compare like with like: the single runs are the batch's first n_single insertions
    batch_steps = rb.steps.mean()
    single_steps = rb.steps[:n_single].mean()
    ratio = (batch_per / batch_steps) / (single_per / single_steps)
    # the batch shares only the interpreter and BLAS-chunk overheads: every row still needs its own
    # kinematics, queries and contact solve, so the ratio is bounded below by their share of a
    # single step
    return {
        "value": ratio,
        "batch_size": B,
        "batch_per_insertion_s": batch_per,
        "single_per_insertion_s": single_per,
        "per_step_normalised": True,
        "max_rel_diff_single_vs_batched": worst,
        "anatomy": name,
        "batch_us_per_row_step": 1e6 * batch_per / batch_steps,
        "single_us_per_step": 1e6 * single_per / single_steps,
    }
