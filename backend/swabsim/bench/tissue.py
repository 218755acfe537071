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
    with the paper's law, measured side by side in alternating rounds (three; the fastest of each
    law), no early stop: the per-step cost. Both at the paper preset's step travel (0.25 radii), so
    that the two batches take the same steps; timed in this process's CPU time (on a shared machine
    the wall clock also counts the waits for a core)."""
    name, a, field, target = _case()
    B = 8 if quick else 32
    T = 1.0 if quick else 7.0
    s, e = _lines(a, B, seed=21)
    f = np.random.default_rng(22).uniform(0.05, 0.5, B)
    rounds = 1 if quick else 3
    laws = ("paper", "mucosa")
    for law in laws:  # compile and warm the caches of both paths first
        simulate_batch(s[:2], e[:2], f[:2], field=field, target=target, contact=ContactParams.preset(law),
                       time_limit=0.05, early_stop=False)  # fmt: skip
    walls = {law: [] for law in laws}
    out = {}
    k = 0
    for _ in range(rounds):  # alternate the two laws, so that a load change on a shared machine hits both
        for law in laws:
            t0 = time.process_time()
            r = simulate_batch(s, e, f, field=field, target=target, contact=ContactParams.preset(law), time_limit=T,
                               early_stop=False, max_step_travel=0.25,
                               progress=None if progress is None else (lambda x, k=k: progress((k + x) / (2 * rounds))))  # fmt: skip
            walls[law].append(time.process_time() - t0)
            k += 1
            out[law] = {"row_steps": int(r.steps.sum()), "reached": int(r.reached.sum()),
                        "contact_steps": int(r.contact_steps.sum())}  # fmt: skip
    for law in laws:  # the fastest round of each: the least disturbed by other work
        out[law]["wall_s"] = min(walls[law])
        out[law]["wall_s_rounds"] = walls[law]
        out[law]["us_per_row_step"] = 1e6 * min(walls[law]) / out[law]["row_steps"]
    ratio = out["mucosa"]["us_per_row_step"] / out["paper"]["us_per_row_step"]
    return {"value": ratio, "anatomy": name, "rows": B, "time_limit_s": T, **out}
