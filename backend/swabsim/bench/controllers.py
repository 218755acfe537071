"""Bench rows of the insertion controllers (issue 15): what the velocity servo costs per step over
the constant push."""

from __future__ import annotations

import time

import numpy as np

from . import row
from .core import _case, _lines


@row("controller_step_cost_ratio", "ratio", goal=1.2)
def controller_step_cost_ratio(quick: bool, progress=None) -> dict:
    """A batch of 7 s phantom insertions (1 s with --quick) with the velocity controller (its defaults,
    the force as its limit) over the same batch with the constant force, per row-step, measured side
    by side in alternation (two rounds, the faster of each kept). No target and no early stop: every
    row runs the whole time, so the batches are the same size throughout (rows that arrive early
    would leave a smaller batch, whose steps cost more per row).
    Also reported: the same ratio with the servo pinned at its limit (a speed it cannot reach: the
    constant push's trajectory bit for bit, so only the controller's own work differs)."""
    from ..physics import simulate_batch
    from ..physics.controllers import Controller

    name, a, field, _ = _case()
    B = 8 if quick else 32
    T = 1.0 if quick else 7.0
    s, e = _lines(a, B, seed=31)
    f = np.random.default_rng(32).uniform(0.05, 0.5, B)
    cases = {
        "constant-force": Controller(),
        "velocity": Controller("velocity"),
        "velocity_pinned": Controller("velocity", speed=100.0, ramp_time=0.0),
    }
    for c in cases.values():  # compiled and warm
        simulate_batch(
            s[:2], e[:2], f[:2], field=field, target=None, time_limit=0.05, early_stop=False, controller=c
        )
    out: dict[str, dict] = {}
    runs = [(k, c) for _ in range(2) for k, c in cases.items()]
    for i, (key, c) in enumerate(runs):
        t0 = time.perf_counter()
        r = simulate_batch(s, e, f, field=field, target=None, time_limit=T, early_stop=False, controller=c,
                           progress=None if progress is None else (lambda x, i=i: progress((i + x) / len(runs))))  # fmt: skip
        wall = time.perf_counter() - t0
        us = 1e6 * wall / r.steps.sum()
        if key not in out or us < out[key]["us_per_row_step"]:
            out[key] = {"wall_s": wall, "row_steps": int(r.steps.sum()), "us_per_row_step": us,
                        "contact_steps": int(r.contact_steps.sum())}  # fmt: skip
    base = out["constant-force"]["us_per_row_step"]
    return {
        "value": out["velocity"]["us_per_row_step"] / base,
        "pinned_ratio": out["velocity_pinned"]["us_per_row_step"] / base,
        "anatomy": name,
        "rows": B,
        "time_limit_s": T,
        **out,
    }
