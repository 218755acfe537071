"""Spans of successful insertion lines (paper Fig. 6).

``samples`` lines are drawn as in the sweep (s uniform in S, e uniform in E, f_a uniform in
[force_min, force_max], force_max defaulting to the largest threshold; same seed, same sample). For
each threshold t the span is the convex hull of the endpoints {s_i} and {e_i} of the lines that reached
the target with f_a <= t: the smallest convex solid containing every such segment. The optimised
paths (``optimized``) get a hull of their own. A hull of fewer than four affinely independent points
(e.g. one optimised line) is the hull of the points dilated by ``DEGENERATE_PAD_M`` (a thin solid),
and says so (``dilated: true``).

Meshes: one binary STL per hull (``span_le_<t>N.stl``, ``span_optimized.stl``) and one GLB scene with
all of them (``spans.glb``, one named, coloured node per hull), in the anatomy's frame, metres.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import figures
from .output import anatomy_hash, provenance
from .parallel import engine_options, run_lines, setup
from .params import EngineOptions, SpansParams
from .paths import resolve_path
from .runner import JobOutput, kind
from .summaries import SpansSummary
from .sweep import sample_lines

__all__ = [
    "DEGENERATE_PAD_M",
    "SPAN_COLORS",
    "Span",
    "SpansResult",
    "build_spans",
    "hull_mesh",
    "run_spans",
    "spans",
    "spans_from_sweep",
    "spans_output",
]

DEGENERATE_PAD_M = 0.25e-3
SPAN_COLORS = ["#1f5fbf", "#e0b000", "#2a9d3a", "#8e44ad", "#17becf", "#7f7f7f", "#bcbd22", "#8c564b"]
OPTIMIZED_COLOR = "#d62728"


def hull_mesh(points, pad: float = DEGENERATE_PAD_M):
    """Convex hull of points (n, 3) as a watertight ``trimesh.Trimesh`` with outward normals, and
    whether it had to be dilated; (None, False) without points."""
    import trimesh

    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) == 0:
        return None, False
    centred = pts - pts.mean(axis=0)
    rank = np.linalg.matrix_rank(centred, tol=1e-9) if len(pts) >= 4 else 0
    dilated = rank < 3
    if dilated:
        ball = trimesh.creation.icosphere(subdivisions=1, radius=pad).vertices
        pts = (pts[:, None, :] + ball[None, :, :]).reshape(-1, 3)
    mesh = trimesh.convex.convex_hull(pts)
    return mesh, dilated


@dataclass(frozen=True)
class Span:
    """One hull: its name, the force bound (None for the optimised paths), the lines in it."""

    name: str
    force_max_N: float | None
    lines: int
    mesh: object = field(repr=False)
    dilated: bool = False
    color: str = "#000000"

    def to_json(self) -> dict:
        m = self.mesh
        return {
            "name": self.name,
            "force_max_N": self.force_max_N,
            "lines": self.lines,
            "dilated": self.dilated,
            "volume_m3": float(m.volume) if m is not None else None,
            "vertices": len(m.vertices) if m is not None else 0,
            "faces": len(m.faces) if m is not None else 0,
            "bounds_m": m.bounds.tolist() if m is not None else None,
            "file": f"{self.name}.stl" if m is not None else None,
            "color": self.color,
        }


@dataclass(frozen=True)
class SpansResult:
    params: SpansParams
    spans: tuple[Span, ...]
    lines: dict = field(repr=False)
    optimized_starts: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    optimized_ends: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    wall_time_s: float = 0.0

    def to_json(self) -> dict:
        return {
            "samples": len(self.lines["forces"]),
            "force_range_N": [float(self.lines["forces"].min()), float(self.lines["forces"].max())],
            "reached": int(np.sum(self.lines["reached"])),
            "spans": [s.to_json() for s in self.spans],
            "glb": "spans.glb",
            "wall_time_s": self.wall_time_s,
            "engine_time_s": float(self.lines["wall_time_s"]),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.lines.items() if np.ndim(v) > 0}
        out["optimized_starts"] = self.optimized_starts
        out["optimized_ends"] = self.optimized_ends
        for s in self.spans:
            if s.mesh is not None:
                out[f"{s.name}_vertices"] = np.asarray(s.mesh.vertices)
                out[f"{s.name}_faces"] = np.asarray(s.mesh.faces)
        return out

    def files(self) -> dict[str, bytes]:
        import trimesh

        out = {}
        scene = trimesh.Scene()
        for s in self.spans:
            if s.mesh is None:
                continue
            out[f"{s.name}.stl"] = s.mesh.export(file_type="stl")
            m = s.mesh.copy()
            rgba = [int(s.color[i : i + 2], 16) for i in (1, 3, 5)] + [110]
            m.visual.face_colors = np.tile(rgba, (len(m.faces), 1))
            scene.add_geometry(m, node_name=s.name, geom_name=s.name)
        if scene.geometry:
            out["spans.glb"] = scene.export(file_type="glb")
        return out


def _threshold_name(t: float) -> str:
    return f"span_le_{t:g}N"


def _coerce(params, fields) -> SpansParams:
    if params is None:
        return SpansParams(**fields)
    if isinstance(params, dict):
        return SpansParams.model_validate({**params, **fields})
    if fields:
        return SpansParams.model_validate({**params.model_dump(), **fields})
    return params


def build_spans(p: SpansParams, anatomy, lines: dict, *, wall_time_s: float = 0.0) -> SpansResult:
    """Hulls from already simulated lines: ``lines`` holds ``starts``, ``ends`` (n, 3), ``forces`` and
    ``reached`` (n,) (e.g. a sweep's arrays; see :func:`spans`)."""
    opt_lines = [resolve_path(anatomy, spec) for spec in p.optimized]
    starts, ends = np.asarray(lines["starts"], float), np.asarray(lines["ends"], float)
    forces, ok = np.asarray(lines["forces"], float), np.asarray(lines["reached"], bool)
    out = []
    for i, t in enumerate(sorted(set(p.thresholds))):
        m = ok & (forces <= t)
        mesh, dil = hull_mesh(np.concatenate([starts[m], ends[m]]))
        out.append(
            Span(
                name=_threshold_name(t),
                force_max_N=float(t),
                lines=int(m.sum()),
                mesh=mesh,
                dilated=dil,
                color=SPAN_COLORS[i % len(SPAN_COLORS)],
            )
        )
    os_ = np.array([s for s, _ in opt_lines]).reshape(-1, 3)
    oe_ = np.array([e for _, e in opt_lines]).reshape(-1, 3)
    if len(opt_lines):
        mesh, dil = hull_mesh(np.concatenate([os_, oe_]))
        out.append(
            Span(
                name="span_optimized",
                force_max_N=None,
                lines=len(opt_lines),
                mesh=mesh,
                dilated=dil,
                color=OPTIMIZED_COLOR,
            )
        )
    return SpansResult(
        params=p,
        spans=tuple(out),
        lines=dict(lines),
        optimized_starts=os_,
        optimized_ends=oe_,
        wall_time_s=wall_time_s,
    )


def spans(
    params: SpansParams | dict | None = None,
    /,
    *,
    client=None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    chunk: int = 128,
    **fields,
) -> SpansResult:
    """Hulls of successful lines per force bound, and of the optimised paths (see the module docstring)."""
    p = _coerce(params, fields)
    t0 = time.perf_counter()
    opts = engine_options(p)
    anatomy = setup(opts)[0]
    for spec in p.optimized:  # fail before simulating
        resolve_path(anatomy, spec)
    top = p.force_max if p.force_max is not None else max(p.thresholds)
    starts, ends, forces = sample_lines(anatomy, p.samples, p.force_min, top, p.seed)
    lines = run_lines(
        opts, starts, ends, forces, client=client, chunk=chunk, progress=progress, cancelled=cancelled
    )
    lines.update(starts=starts, ends=ends, forces=forces)
    return build_spans(p, anatomy, lines, wall_time_s=time.perf_counter() - t0)


def spans_output(res: SpansResult, anatomy, p: SpansParams, **provenance_extra) -> JobOutput:
    """The job output (summary with provenance, arrays, figures, meshes) of a spans result."""
    summary = res.to_json()
    summary["provenance"] = provenance("spans", p, anatomy, **provenance_extra)
    figs = {
        "span_top": figures.span_view(res, anatomy, "top"),
        "span_side": figures.span_view(res, anatomy, "side"),
    }
    return JobOutput(summary=summary, arrays=res.arrays(), figures=figs, files=res.files())


def spans_from_sweep(folder, thresholds=None, optimized=()) -> JobOutput:
    """Spans from a finished sweep's output folder (``swabsim sweep --out DIR``) without simulating
    again: its lines, outcomes, anatomy and engine options (from its provenance). The output's
    provenance carries ``from_sweep`` (the folder and the sweep's provenance)."""
    folder = Path(folder)
    try:
        summary = json.loads((folder / "summary.json").read_text())
        arrays = np.load(folder / "arrays.npz")
    except (OSError, ValueError) as exc:
        raise ValueError(f"from_sweep: cannot read a sweep output in {str(folder)!r} ({exc})") from None
    prov = summary.get("provenance") or {}
    if prov.get("kind") != "sweep":
        raise ValueError(f"from_sweep: {str(folder)!r} is not a sweep output (kind {prov.get('kind')!r})")
    sp = prov["params"]
    # the sweep's anatomy, engine, swab and tissue (a sweep from before these were options: defaults)
    fields = {k: sp[k] for k in (*EngineOptions.model_fields, "seed") if k in sp}
    fields["samples"] = int(sp["samples"])
    fields["force_min"], fields["force_max"] = float(sp["force_min"]), float(sp["force_max"])
    if thresholds is not None:
        fields["thresholds"] = list(thresholds)
    fields["optimized"] = list(optimized)
    p = SpansParams.model_validate(fields)
    anatomy = setup(engine_options(p))[0]
    if prov.get("anatomy_sha256") not in (None, anatomy_hash(anatomy)[0]):
        raise ValueError(f"from_sweep: the sweep ran on a different {p.anatomy!r} (anatomy hash differs)")
    lines = {
        k: arrays[k]
        for k in arrays.files
        if k
        in (
            "starts",
            "ends",
            "forces",
            "reached",
            "objective",
            "mean_strain_energy_J",
            "mean_contact_force_N",
        )
    }
    lines["wall_time_s"] = np.asarray(0.0)
    res = build_spans(p, anatomy, lines)
    return spans_output(res, anatomy, p, from_sweep={"folder": str(folder), "provenance": prov})


@kind(
    "spans",
    summary=SpansSummary,
    description="convex hulls of reaching lines per force bound (Fig. 6)",
)
def run_spans(p: SpansParams, *, progress, cancelled, client=None) -> JobOutput:
    anatomy = setup(engine_options(p))[0]
    res = spans(p, client=client, cancelled=cancelled, progress=lambda f: progress(f, "spans"))
    return spans_output(res, anatomy, p)
