"""Bench rows of the tissue laws (issue 18): what the mucosa law costs over the paper's spring."""

from __future__ import annotations

import time

import numpy as np

from ..physics import ContactParams, simulate_batch
from . import row
from .core import _case, _lines


@row("tissue_step_cost_ratio", "ratio", goal=1.3)
def tissue_step_cost_ratio(quick: bool, progress=None) -> dict:
    """A batch of 7 s phantom insertions (1 s with --quick) with the mucosa law over the same batch
    with the paper's law, measured side by side (no early stop: the per-step cost)."""
    name, a, field, target = _case()
    B = 8 if quick else 32
    T = 1.0 if quick else 7.0
    s, e = _lines(a, B, seed=21)
    f = np.random.default_rng(22).uniform(0.05, 0.5, B)
    out = {}
    for i, law in enumerate(("paper", "mucosa")):
        c = ContactParams.preset(law)
        simulate_batch(
            s[:2], e[:2], f[:2], field=field, target=target, contact=c, time_limit=0.05, early_stop=False
        )
        t0 = time.perf_counter()
        r = simulate_batch(s, e, f, field=field, target=target, contact=c, time_limit=T, early_stop=False,
                           progress=None if progress is None else (lambda x, i=i: progress(0.5 * (i + x))))  # fmt: skip
        wall = time.perf_counter() - t0
        out[law] = {"wall_s": wall, "row_steps": int(r.steps.sum()), "us_per_row_step": 1e6 * wall / r.steps.sum(),
                    "reached": int(r.reached.sum()), "contact_steps": int(r.contact_steps.sum())}  # fmt: skip
    ratio = out["mucosa"]["us_per_row_step"] / out["paper"]["us_per_row_step"]
    return {"value": ratio, "anatomy": name, "rows": B, "time_limit_s": T, **out}
