"""Perturbation contours about an optimum (s*, e*) (paper Fig. 7 and 8).

Three grids of ``grid x grid`` lines each, at a fixed force, in the anatomy's clinical frame
(:mod:`swabsim.studies.paths`; d* = (e* - s*)/|e* - s*| with clinical angles (pitch*, yaw*)):

``rotate_start`` (a)
    x = delta yaw, y = delta pitch (deg, in [-span_deg, span_deg]): the line keeps its start s* and
    takes the direction d(pitch* + dy, yaw* + dx); its end is s* + |e* - s*| d.
``rotate_end`` (b)
    The same angles, but the line keeps its end e*; its start is where the line through e* with the
    new direction meets the nostril ellipse's plane (so the tip still starts at the nostril).
``translate`` (c)
    x, y = transverse offsets (mm, in [-span_mm, span_mm]) along h = the medial direction made
    orthogonal to d* (positive = towards the septum) and v = d* x h (positive = superior); both
    points move by x h + y v, the direction stays d*.

Grid cell [iy, ix] is (x[ix], y[iy]). Lines that do not reach the target are masked in the
figures (objective = penalty). Per mode the summary gives the objective at the centre and how fast it
rises: over the grid points within ``rise_radius`` (1 deg for rotations, 2 mm for the translation) of
the centre, the largest log10(objective / centre objective) among reaching points and the fraction of
points that do not reach.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import figures
from .optimize import optimize
from .output import provenance
from .parallel import engine_options, run_lines, setup
from .params import PerturbParams
from .paths import clinical_frame, describe_path, resolve_path
from .runner import JobOutput, kind
from .summaries import PerturbSummary

__all__ = [
    "RISE_RADIUS",
    "ModeGrid",
    "PerturbResult",
    "perturb",
    "perturbation_lines",
    "run_perturb",
]

RISE_RADIUS = {"rotate_start": 1.0, "rotate_end": 1.0, "translate": 2.0}


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def perturbation_lines(anatomy, start, end, mode: str, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Lines of one perturbation grid: x (gx,), y (gy,) -> starts, ends (gy, gx, 3) (see module doc)."""
    s0, e0 = np.asarray(start, float), np.asarray(end, float)
    frame = clinical_frame(anatomy)
    d0 = e0 - s0
    length = float(np.linalg.norm(d0))
    d0 = d0 / length
    X, Y = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
    if mode in ("rotate_start", "rotate_end"):
        pitch0, yaw0 = frame.angles(d0)
        p, yw = np.deg2rad(pitch0 + Y), np.deg2rad(yaw0 + X)
        d = (
            np.cos(p)[..., None]
            * (np.cos(yw)[..., None] * frame.posterior + np.sin(yw)[..., None] * frame.medial)
            + np.sin(p)[..., None] * frame.up
        )
        if mode == "rotate_start":
            return np.broadcast_to(s0, d.shape).copy(), s0 + length * d
        nostril = anatomy.nostril
        c, n = np.asarray(nostril.center), np.asarray(nostril.normal)
        denom = d @ n
        t = np.where(
            np.abs(denom) > 1e-9, ((e0 - c) @ n) / np.where(np.abs(denom) > 1e-9, denom, 1.0), length
        )
        return e0 - t[..., None] * d, np.broadcast_to(e0, d.shape).copy()
    if mode == "translate":
        h = _unit(frame.medial - (frame.medial @ d0) * d0)
        v = np.cross(d0, h)
        if v @ frame.up < 0:
            v = -v
        off = 1e-3 * (X[..., None] * h + Y[..., None] * v)
        return s0 + off, e0 + off
    raise ValueError(f"modes: unknown perturbation mode {mode!r}")


@dataclass(frozen=True)
class ModeGrid:
    """One perturbation grid: axes x (g,), y (g,); objective, reached, energy (g, g); lines (g, g, 3)."""

    mode: str
    x: np.ndarray
    y: np.ndarray
    unit: str
    objective: np.ndarray
    reached: np.ndarray
    energy: np.ndarray
    contact_force: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    center_objective: float
    center_reached: bool

    def summary(self) -> dict:
        X, Y = np.meshgrid(self.x, self.y)
        r = RISE_RADIUS[self.mode]
        near = np.hypot(X, Y) <= r + 1e-12
        ok = self.reached
        rise = None
        if self.center_reached and (near & ok).any():
            rise = float(np.max(np.log10(self.objective[near & ok] / self.center_objective)))
        best = None
        if ok.any():
            iy, ix = np.unravel_index(np.argmin(np.where(ok, self.objective, np.inf)), ok.shape)
            best = {
                "x": float(self.x[ix]),
                "y": float(self.y[iy]),
                "objective": float(self.objective[iy, ix]),
            }
        return {
            "mode": self.mode,
            "unit": self.unit,
            "grid": [len(self.y), len(self.x)],
            "x_range": [float(self.x[0]), float(self.x[-1])],
            "y_range": [float(self.y[0]), float(self.y[-1])],
            "center_objective": self.center_objective,
            "center_reached": self.center_reached,
            "reached_fraction": float(ok.mean()),
            "objective_min_reached": float(self.objective[ok].min()) if ok.any() else None,
            "objective_max_reached": float(self.objective[ok].max()) if ok.any() else None,
            "best": best,
            "rise_radius": r,
            "max_log10_rise_within_radius": rise,
            "unreached_fraction_within_radius": float(1.0 - ok[near].mean()) if near.any() else None,
        }


@dataclass(frozen=True)
class PerturbResult:
    params: PerturbParams
    start: tuple
    end: tuple
    clinical: dict = field(repr=False)
    grids: tuple[ModeGrid, ...] = ()
    center_optimization: dict | None = field(default=None, repr=False)
    wall_time_s: float = 0.0
    engine_time_s: float = 0.0

    def to_json(self) -> dict:
        return {
            "force_N": self.params.force,
            "center": {
                "start": list(self.start),
                "end": list(self.end),
                **{
                    k: self.clinical[k]
                    for k in ("pitch_deg", "yaw_deg", "offset_mm", "offset_fraction_to_ala")
                },
            },
            "modes": {g.mode: g.summary() for g in self.grids},
            "center_optimization": self.center_optimization,
            "wall_time_s": self.wall_time_s,
            "engine_time_s": self.engine_time_s,
        }

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"center_start": np.asarray(self.start), "center_end": np.asarray(self.end)}
        for g in self.grids:
            for k in ("x", "y", "objective", "reached", "energy", "contact_force", "starts", "ends"):
                out[f"{g.mode}_{k}"] = np.asarray(getattr(g, k))
        return out


def perturb(
    params: PerturbParams | dict | None = None,
    /,
    *,
    client=None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    chunk: int = 128,
    **fields,
) -> PerturbResult:
    """Objective grids about (s*, e*) (see the module docstring); fields as in :class:`PerturbParams`.
    Without ``center`` the optimum at ``force`` is found first (:func:`~swabsim.studies.optimize.optimize`
    with its defaults and this seed)."""
    if params is None:
        params = PerturbParams(**fields)
    elif isinstance(params, dict):
        params = PerturbParams.model_validate({**params, **fields})
    elif fields:
        params = PerturbParams.model_validate({**params.model_dump(), **fields})
    p = params
    t0 = time.perf_counter()
    opts = engine_options(p)
    anatomy = setup(opts)[0]
    progress = progress or (lambda f: None)
    center_opt = None
    opt_share = 0.0
    if p.center is not None:
        s0, e0 = resolve_path(anatomy, p.center)
    else:
        opt_share = 0.2
        res = optimize(
            **opts.model_dump(),  # the run's anatomy, engine, swab and tissue
            force=p.force,
            seed=p.seed,
            client=client,
            cancelled=cancelled,
            progress=lambda f: progress(opt_share * f),
        )
        center_opt = res.to_json()
        center_opt.pop("runs", None)
        s0, e0 = np.asarray(res.best.best.start), np.asarray(res.best.best.end)
    g = p.grid
    modes = list(dict.fromkeys(p.modes))
    axes = {}
    all_s, all_e = [s0[None]], [e0[None]]
    for m in modes:
        span = p.span_mm if m == "translate" else p.span_deg
        x = y = np.linspace(-span, span, g)
        S, E = perturbation_lines(anatomy, s0, e0, m, x, y)
        axes[m] = (x, y)
        all_s.append(S.reshape(-1, 3))
        all_e.append(E.reshape(-1, 3))
    starts, ends = np.concatenate(all_s), np.concatenate(all_e)
    lines = run_lines(
        opts,
        starts,
        ends,
        np.full(len(starts), p.force),
        client=client,
        chunk=chunk,
        cancelled=cancelled,
        progress=lambda f: progress(opt_share + (1 - opt_share) * f),
    )
    grids = []
    for i, m in enumerate(modes):
        sl = slice(1 + i * g * g, 1 + (i + 1) * g * g)
        x, y = axes[m]

        def grid(key, _sl=sl):
            return lines[key][_sl].reshape(g, g)

        grids.append(
            ModeGrid(
                mode=m,
                x=x,
                y=y,
                unit="mm" if m == "translate" else "deg",
                objective=grid("objective"),
                reached=grid("reached").astype(bool),
                energy=grid("mean_strain_energy_J"),
                contact_force=grid("mean_contact_force_N"),
                starts=starts[sl].reshape(g, g, 3),
                ends=ends[sl].reshape(g, g, 3),
                center_objective=float(lines["objective"][0]),
                center_reached=bool(lines["reached"][0]),
            )
        )
    return PerturbResult(
        params=p,
        start=tuple(map(float, s0)),
        end=tuple(map(float, e0)),
        clinical=describe_path(anatomy, s0, e0),
        grids=tuple(grids),
        center_optimization=center_opt,
        wall_time_s=time.perf_counter() - t0,
        engine_time_s=float(lines["wall_time_s"]),
    )


@kind(
    "perturb",
    summary=PerturbSummary,
    description="objective contours about an optimum (Fig. 7, 8)",
)
def run_perturb(p: PerturbParams, *, progress, cancelled, client=None) -> JobOutput:
    anatomy = setup(engine_options(p))[0]
    res = perturb(p, client=client, cancelled=cancelled, progress=lambda f: progress(f, "perturbing"))
    summary = res.to_json()
    summary["provenance"] = provenance("perturb", p, anatomy)
    figs = {f"contour_{g.mode}": figures.perturb_contour(g) for g in res.grids}
    return JobOutput(summary=summary, arrays=res.arrays(), figures=figs)
