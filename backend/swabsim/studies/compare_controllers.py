"""``compare-controllers``: the insertion controllers side by side on the same lines.

The lines are the sweep's (:func:`swabsim.studies.sweep.sample_lines`: s uniform in the nostril ellipse,
e uniform in the target ellipse, from ``numpy.random.default_rng(seed)``), all at one force ``force``:
the constant push of ``constant-force`` and the force limit of ``velocity`` and ``admittance`` (unless
``force_limit`` is given). Every controller runs every line with the same engine options; ``optimum``
(a path) is run once more per controller with a trace, for its force-depth curve.

Per controller: success (reached, with its Wilson 95 % interval), aborts, escapes, the peak contact
force and the peak grasp force over the lines (median, 90th percentile, max), the time to reach
(median, mean, 90th percentile over the lines that reached), and the arrival detector's precision,
recall and delay (:func:`detector_stats`). The dwell after arrival defaults to 0.3 s here (the
detector needs to see the tip meet the back wall; the statistics are those at arrival either way).
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from . import figures
from .arrival import DETECT_EARLY_S, detector_stats
from .kinds import JobOutput, kind
from .output import provenance
from .parallel import engine_options, run_lines, setup
from .params import DWELL, FORCE, LIMITS, EngineOptions, PathSpec, Seed
from .paths import resolve_path
from .simulate_job import controller_params
from .summaries import Summary
from .sweep import sample_lines, wilson_interval

ControllerName = Literal["constant-force", "velocity", "admittance"]

__all__ = [
    "DETECT_EARLY_S",
    "CompareControllersParams",
    "CompareControllersSummary",
    "compare_controllers",
    "detector_stats",
    "run_compare_controllers",
]


def _spread(x) -> dict | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "max": float(x.max())}


class CompareControllersParams(EngineOptions):
    """The controllers side by side on the same seeded lines (see the module docstring)."""

    controllers: list[ControllerName] = Field(
        default_factory=lambda: ["constant-force", "velocity", "admittance"],
        min_length=1,
        max_length=3,
        description="Controllers to compare (each once).",
    )
    samples: int = Field(200, ge=0, le=LIMITS.max_samples, description="Random lines (S to E).")
    seed: Seed = 0
    force: float = FORCE.field(0.08, description="The push (constant-force) and the force limit (others)")
    optimum: PathSpec | None = Field(None, description="A line run once more per controller with a trace.")
    dwell: float = DWELL.field(0.3)

    @model_validator(mode="after")
    def _check(self):
        if self.controller != "constant-force":
            raise ValueError("controller: compare-controllers runs the ones listed in controllers")
        if len(set(self.controllers)) != len(self.controllers):
            raise ValueError("controllers: each controller once")
        if self.samples == 0 and self.optimum is None:
            raise ValueError("samples: must be > 0 unless an optimum is given")
        return self


class CompareControllersSummary(Summary):
    """``swabsim compare-controllers --json``: one row per controller."""

    samples: int
    force_N: float
    seed: int
    rows: list[dict] = Field(
        description="Per controller: success, aborts, peak forces, time to reach, detector."
    )
    wall_time_s: float
    engine_time_s: float


def _row(name: str, lines: dict) -> dict:
    reached = np.asarray(lines["reached"], bool)
    n = len(reached)
    k = int(reached.sum())
    lo, hi = wilson_interval(k, n)
    t = np.asarray(lines["time_to_reach_s"], float)
    return {
        "controller": name,
        "lines": n,
        "reached": k,
        "success_rate": k / n if n else None,
        "success_ci": [float(lo), float(hi)],
        "aborted": int(np.sum(lines["aborted"])),
        "aborted_unreached": int(np.sum(np.asarray(lines["aborted"], bool) & ~reached)),
        "escaped": int(np.sum(lines["escaped"])),
        "diverged": int(np.sum(lines["diverged"])),
        "peak_contact_force_N": _spread(lines["max_contact_force_N"]),
        "peak_grasp_force_N": _spread(lines["max_grasp_force_N"]),
        "time_to_reach_s": None if k == 0 else {**_spread(t[reached]), "mean": float(t[reached].mean())},
        "median_strain_energy_reached_J": float(np.median(lines["mean_strain_energy_J"][reached]))
        if k
        else None,
        "detector": detector_stats(reached, t, lines["arrival_detected_s"]),
    }


def _optimum_run(opts: EngineOptions, start, end, force: float) -> dict:
    """One traced run of the optimum line with ``opts``' controller: its result and force-depth curve."""
    from ..physics import simulate

    _, field, target, swab, contact = setup(opts)
    r = simulate(
        start, end, force, field=field, target=target, swab=swab, contact=contact, dt=opts.dt, max_step_travel=opts.max_step_travel,
        time_limit=opts.time_limit, stall_time=opts.stall_time, trace_every=0.005, controller=controller_params(opts),
    )  # fmt: skip
    keys = (
        "reached", "time_to_reach_s", "mean_strain_energy_J", "max_contact_force_N", "max_grasp_force_N",
        "aborted", "abort_time_s", "arrival_detected_s", "escaped",
    )  # fmt: skip
    d = r.to_json()
    return {
        "result": {k: d[k] for k in keys},
        "t": r.trace.t,
        "force_depth": r.trace.force_depth,
        "grasp_force_command": r.trace.grasp_force_command,
    }


def compare_controllers(p: CompareControllersParams, *, client=None, cancelled=None, progress=None) -> dict:
    """The comparison as ``{"summary", "arrays", "curves"}`` (see the module docstring)."""
    t0 = time.perf_counter()
    base = engine_options(p)
    anatomy = setup(base)[0]
    starts, ends, forces = sample_lines(anatomy, p.samples, p.force, p.force, p.seed)
    rows, arrays, curves = [], {"starts": starts, "ends": ends}, {}
    engine_s = 0.0
    n_c = len(p.controllers)
    for i, name in enumerate(p.controllers):
        opts = EngineOptions.of(p, controller=name)

        def sub(f, _i=i):
            if progress is not None:
                progress((_i + min(max(float(f), 0.0), 1.0)) / n_c)

        row = {"controller": name, "lines": 0}
        if p.samples:
            lines = run_lines(opts, starts, ends, forces, client=client, progress=sub, cancelled=cancelled)
            engine_s += float(lines["wall_time_s"])
            row = _row(name, lines)
            for key in ("reached", "time_to_reach_s", "max_contact_force_N", "max_grasp_force_N",
                        "aborted", "arrival_detected_s", "mean_strain_energy_J", "escaped"):  # fmt: skip
                arrays[f"{name}_{key}"] = np.asarray(lines[key])
        if p.optimum is not None:
            s, e = resolve_path(anatomy, p.optimum, check=True)
            run = _optimum_run(opts, s, e, p.force)
            row["optimum"] = run["result"]
            curves[name] = run
            arrays[f"optimum_{name}_t"] = run["t"]
            arrays[f"optimum_{name}_force_depth"] = run["force_depth"]
        rows.append(row)
    summary = {
        "samples": p.samples,
        "force_N": p.force,
        "seed": p.seed,
        "rows": rows,
        "wall_time_s": time.perf_counter() - t0,
        "engine_time_s": engine_s,
    }
    return {"summary": summary, "arrays": arrays, "curves": curves}


@kind(
    "compare-controllers",
    summary=CompareControllersSummary,
    description="the insertion controllers side by side: success, peak contact and grasp forces, time to "
    "reach, arrival detection",
)
def run_compare_controllers(p: CompareControllersParams, *, progress, cancelled, client=None) -> JobOutput:
    anatomy = setup(engine_options(p))[0]
    res = compare_controllers(
        p, client=client, cancelled=cancelled, progress=lambda f: progress(f, "comparing")
    )
    summary = res["summary"]
    summary["provenance"] = provenance("compare-controllers", p, anatomy)
    figs = {}
    if p.samples:
        figs["controllers"] = figures.controller_comparison(summary["rows"], res["arrays"])
    if res["curves"]:
        figs["force_depth"] = figures.force_depth_curves(res["curves"])
    return JobOutput(summary=summary, arrays=res["arrays"], figures=figs)
