"""Force sweep (paper Fig. 3 and 4): success probability and response forces against f_a.

n insertions with s uniform (area-uniform) in the nostril ellipse S, e uniform in the target ellipse E
and f_a uniform in [force_min, force_max], drawn from ``numpy.random.default_rng(seed)`` in that order
(all starts, then all ends, then all forces), so a seed fixes the sample whatever the workers.

Per force bin (``bins`` equal-width bins over [force_min, force_max]):

* success rate k/n with a **Wilson score** 95 % interval (no continuity correction; the same as
  ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``);
* the distribution of the time-averaged response (contact) force of every insertion in the bin:
  quartiles (q1, median, q3) and whiskers spanning the whole range (min, max), as in Fig. 4; the same
  for the reaching insertions only.

Plateau: success is fitted as a non-decreasing function of f_a (isotonic regression of the 0/1
outcomes, ``scipy.optimize.isotonic_regression``); the plateau is the pooled success rate of the
upper quarter of the force range, and ``force_at_90pct_plateau_N`` the lowest force at which the
fitted curve reaches 90 % of it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import figures
from .arrival import detector_stats
from .output import provenance
from .parallel import engine_options, run_lines, setup
from .params import SweepParams
from .runner import JobOutput, kind
from .starts import clear_fraction, clear_starts
from .summaries import SweepSummary

__all__ = [
    "SweepBin",
    "SweepResult",
    "bin_sweep",
    "clear_fraction",
    "clear_starts",
    "plateau_force",
    "run_sweep",
    "sample_lines",
    "sweep",
    "wilson_interval",
]

Z95 = 1.959963984540054  #: two-sided 95 % normal quantile


def wilson_interval(k, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k/n (arrays broadcast); n = 0 gives (0, 1)."""
    k = np.asarray(k, float)
    n = np.asarray(n, float)
    nn = np.maximum(n, 1.0)
    phat = k / nn
    denom = 1.0 + z * z / nn
    centre = (phat + z * z / (2.0 * nn)) / denom
    half = z * np.sqrt(phat * (1.0 - phat) / nn + z * z / (4.0 * nn * nn)) / denom
    low = np.where(k <= 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    high = np.where(k >= n, 1.0, np.clip(centre + half, 0.0, 1.0))
    low = np.where(n > 0, low, 0.0)
    high = np.where(n > 0, high, 1.0)
    return low, high


def plateau_force(
    forces, success, fraction: float = 0.9, upper_quarter: tuple[float, float] | None = None
) -> dict:
    """Isotonic fit of 0/1 ``success`` against ``forces``; the plateau (pooled rate over the upper
    quarter of the force range, or of ``upper_quarter=(lo, hi)``) and the lowest force where the fit
    reaches ``fraction`` of it (None if the plateau is 0)."""
    from scipy.optimize import isotonic_regression

    f = np.asarray(forces, float)
    y = np.asarray(success, float)
    order = np.argsort(f, kind="stable")
    f, y = f[order], y[order]
    fit = isotonic_regression(y, increasing=True).x
    lo, hi = upper_quarter if upper_quarter is not None else (f[0] + 0.75 * (f[-1] - f[0]), f[-1])
    top = (f >= lo) & (f <= hi)
    plateau = float(y[top].mean()) if top.any() else float(fit[-1])
    out = {
        "plateau_success_rate": plateau,
        "plateau_force_range_N": [float(lo), float(hi)],
        "plateau_n": int(top.sum()),
        "force_at_90pct_plateau_N": None,
        "fraction_of_plateau": fraction,
        "plateau_method": "isotonic fit of the 0/1 outcomes; plateau = pooled rate over the upper quarter",
    }
    if plateau > 0:
        hit = np.nonzero(fit >= fraction * plateau - 1e-12)[0]
        if len(hit):
            out["force_at_90pct_plateau_N"] = float(f[hit[0]])
    out["fit_forces_N"] = f
    out["fit_success"] = fit
    return out


def _five(x: np.ndarray) -> list[float] | None:
    if len(x) == 0:
        return None
    q = np.percentile(x, [0, 25, 50, 75, 100])
    return [float(v) for v in q]


@dataclass(frozen=True)
class SweepBin:
    """One force bin of a sweep."""

    force_min_N: float
    force_max_N: float
    n: int
    successes: int
    success_rate: float | None
    ci_low: float
    ci_high: float
    contact_force_quartiles_N: list | None
    """(q1, median, q3) of the mean contact force of every insertion in the bin, N."""
    contact_force_whiskers_N: list | None
    """(min, max): the whiskers span the rest of the range."""
    contact_force_quartiles_reached_N: list | None
    """(q1, median, q3) over the insertions that reached the target only."""
    median_strain_energy_reached_J: float | None

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class SweepResult:
    params: SweepParams
    bins: tuple[SweepBin, ...]
    plateau: dict = field(repr=False)
    lines: dict = field(repr=False)
    """Per-insertion arrays: starts, ends, forces and the engine outputs (:data:`parallel.LINE_KEYS`)."""
    wall_time_s: float

    def to_json(self) -> dict:
        reached = self.lines["reached"]
        pl = {k: v for k, v in self.plateau.items() if not k.startswith("fit_")}
        return {
            "samples": len(reached),
            "success_rate": float(np.mean(reached)),
            "bins": [b.to_json() for b in self.bins],
            **pl,
            "diverged": int(np.sum(self.lines["diverged"])),
            # runs that went through a wall or left the anatomy (never a quiet result), per force bin
            "escaped": int(np.sum(self.lines["escaped"])),
            "escaped_by_bin": [
                int(np.sum(self.lines["escaped"][(f >= b.force_min_N) & (f <= b.force_max_N)]))
                for f in [np.asarray(self.lines["forces"])]
                for b in self.bins
            ],
            "max_compression_mm": float(np.max(self.lines["max_compression_mm"], initial=0.0)),
            # lines whose tip sphere started partly in tissue (a start near the nostril ellipse's rim):
            # the paper samples the whole ellipse, so they stay in the sample, counted
            "starts_overlapping": int(np.sum(np.asarray(self.lines.get("start_overlap_mm", [])) > 0)),
            # lines the stall stop ended (stall_time > 0): not arriving, statistics carried on
            "stalled": int(np.sum(np.isfinite(np.asarray(self.lines.get("stopped_stalled_s", []), float)))),
            # the arrival detector on the grasp force against the geometric arrival (controllers)
            "detector": detector_stats(
                self.lines["reached"], self.lines["time_to_reach_s"], self.lines["arrival_detected_s"]
            ),
            "aborted": int(np.sum(self.lines["aborted"])),
            "wall_time_s": self.wall_time_s,
            "engine_time_s": float(self.lines["wall_time_s"]),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.lines.items() if np.ndim(v) > 0}
        out["bin_edges_N"] = np.array([b.force_min_N for b in self.bins] + [self.bins[-1].force_max_N])
        out["bin_success_rate"] = np.array(
            [np.nan if b.success_rate is None else b.success_rate for b in self.bins]
        )
        out["bin_ci"] = np.array([[b.ci_low, b.ci_high] for b in self.bins])
        out["bin_n"] = np.array([b.n for b in self.bins])
        out["plateau_fit_forces_N"] = self.plateau["fit_forces_N"]
        out["plateau_fit_success"] = self.plateau["fit_success"]
        return out


def sample_lines(anatomy, n: int, force_min: float, force_max: float, seed: int):
    """(starts (n, 3), ends (n, 3), forces (n,)) uniform in S, E and [force_min, force_max]."""
    rng = np.random.default_rng(seed)
    starts = anatomy.nostril.sample(rng, n)
    ends = anatomy.target_ellipse.sample(rng, n)
    forces = rng.uniform(force_min, force_max, n)
    return starts, ends, forces


def bin_sweep(forces, reached, contact, energy, edges) -> tuple[SweepBin, ...]:
    """Bin per-insertion outcomes by force (edges (nb+1,); the last bin is closed)."""
    forces = np.asarray(forces, float)
    reached = np.asarray(reached, bool)
    contact = np.asarray(contact, float)
    energy = np.asarray(energy, float)
    nb = len(edges) - 1
    which = np.clip(np.searchsorted(edges, forces, side="right") - 1, 0, nb - 1)
    out = []
    for b in range(nb):
        m = which == b
        n = int(m.sum())
        k = int(reached[m].sum())
        lo, hi = wilson_interval(k, n)
        c = contact[m]
        cr = contact[m & reached]
        five, fiver = _five(c), _five(cr)
        er = energy[m & reached]
        out.append(
            SweepBin(
                force_min_N=float(edges[b]),
                force_max_N=float(edges[b + 1]),
                n=n,
                successes=k,
                success_rate=(k / n) if n else None,
                ci_low=float(lo),
                ci_high=float(hi),
                contact_force_quartiles_N=five[1:4] if five else None,
                contact_force_whiskers_N=[five[0], five[4]] if five else None,
                contact_force_quartiles_reached_N=fiver[1:4] if fiver else None,
                median_strain_energy_reached_J=float(np.median(er)) if len(er) else None,
            )
        )
    return tuple(out)


def sweep(
    params: SweepParams | dict | None = None,
    /,
    *,
    client=None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    chunk: int = 128,
    **fields,
) -> SweepResult:
    """Run a force sweep (see the module docstring); fields as in :class:`SweepParams`."""
    if params is None:
        params = SweepParams(**fields)
    elif isinstance(params, dict):
        params = SweepParams.model_validate({**params, **fields})
    elif fields:
        params = SweepParams.model_validate({**params.model_dump(), **fields})
    p = params
    t0 = time.perf_counter()
    opts = engine_options(p)
    anatomy = setup(opts)[0]
    starts, ends, forces = sample_lines(anatomy, p.samples, p.force_min, p.force_max, p.seed)
    if p.clear_starts:
        _, field, _, swab, _ = setup(opts)
        starts = clear_starts(anatomy, field, swab.radius, starts, p.seed)
    lines = run_lines(
        opts, starts, ends, forces, client=client, chunk=chunk, progress=progress, cancelled=cancelled
    )
    lines.update(starts=starts, ends=ends, forces=forces)
    edges = np.linspace(p.force_min, p.force_max, p.bins + 1)
    bins = bin_sweep(
        forces, lines["reached"], lines["mean_contact_force_N"], lines["mean_strain_energy_J"], edges
    )
    plateau = plateau_force(forces, lines["reached"])
    return SweepResult(
        params=p, bins=bins, plateau=plateau, lines=lines, wall_time_s=time.perf_counter() - t0
    )


@kind(
    "sweep",
    summary=SweepSummary,
    description="force sweep: success rate and contact forces against f_a (Fig. 3, 4)",
)
def run_sweep(p: SweepParams, *, progress, cancelled, client=None) -> JobOutput:
    anatomy = setup(engine_options(p))[0]
    res = sweep(p, client=client, cancelled=cancelled, progress=lambda f: progress(f, "sweeping"))
    summary = res.to_json()
    summary["provenance"] = provenance("sweep", p, anatomy)
    figs = {"success_rate": figures.sweep_success(res), "contact_force": figures.sweep_contact(res)}
    return JobOutput(summary=summary, arrays=res.arrays(), figures=figs)
