"""Typed, validated parameters of every job kind: the one definition that the CLI, the REST API,
the Dask tasks and the viewer all use. Units are SI (m, N, s); angles in degrees where named ``_deg``.

Each model refuses NaN, infinity, wrong types and out-of-range values with a message that names the
field and the limit (pydantic ``ValidationError``; the API turns it into HTTP 422, the CLI into exit 2).
Checks that need the anatomy (points inside the nostril/target ellipses, known anatomy names) are in
:func:`swabsim.studies.paths.resolve_path` and happen before any job is queued.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "LIMITS",
    "Vec3",
    "PathSpec",
    "EngineOptions",
    "SimulateParams",
    "OptimizeParams",
    "SweepParams",
    "PerturbParams",
    "SpansParams",
    "JOB_MODELS",
]


class _Limits(BaseModel):
    """Job size limits (one place; the API's docs and errors quote these)."""

    max_samples: int = 100_000
    max_grid: int = 200
    max_time_limit_s: float = 60.0
    max_nodes: int = 200
    min_nodes: int = 5
    max_force_N: float = 1.0
    max_coordinate_m: float = 1.0
    max_evaluations: int = 5000
    max_starts: int = 64


LIMITS = _Limits()

Coordinate = Annotated[float, Field(ge=-LIMITS.max_coordinate_m, le=LIMITS.max_coordinate_m)]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class EngineOptions(_Model):
    """Swab discretisation and integrator settings shared by every kind."""

    anatomy: str = Field(
        "phantom",
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_.-]+$",
        description="Anatomy name (see GET /api/v1/anatomies).",
    )
    field: Literal["grid", "exact", "analytic"] | None = Field(
        None, description="Collision field; default: the anatomy's own (grid for meshes)."
    )
    nodes: int = Field(31, ge=LIMITS.min_nodes, le=LIMITS.max_nodes, description="FEM nodes N.")
    length: float = Field(0.15, ge=0.02, le=0.5, description="Free swab length L, m.")
    dt: float = Field(1e-3, ge=1e-5, le=2e-3, description="Time step, s.")
    time_limit: float = Field(7.0, gt=0.0, le=LIMITS.max_time_limit_s, description="Time limit, s.")
    contact_scheme: Literal["implicit", "explicit"] = Field(
        "implicit", description="implicit: stable linearised penalty (default); explicit: the paper's."
    )


class PathSpec(_Model):
    """An insertion line: two points, or a start point with clinical pitch and yaw.

    pitch_deg is relative to the palate plane (negative = down); yaw_deg relative to the septum plane
    (positive = toward the septum). With pitch/yaw the end point is where the line meets the target
    ellipse's plane."""

    start: Vec3 = Field(..., description="Tip start point on the nostril ellipse, m.")
    end: Vec3 | None = Field(None, description="Point on the target ellipse, m.")
    pitch_deg: float | None = Field(None, ge=-89.0, le=89.0)
    yaw_deg: float | None = Field(None, ge=-89.0, le=89.0)

    @model_validator(mode="after")
    def _one_form(self):
        has_angles = self.pitch_deg is not None or self.yaw_deg is not None
        if self.end is not None and has_angles:
            raise ValueError("path: give either end, or pitch_deg and yaw_deg, not both")
        if self.end is None and (self.pitch_deg is None or self.yaw_deg is None):
            raise ValueError("path: end is required unless both pitch_deg and yaw_deg are given")
        if self.end is not None and sum((a - b) ** 2 for a, b in zip(self.start, self.end)) < 1e-12:
            raise ValueError("end: must differ from start (the insertion axis is end - start)")
        return self


class SimulateParams(EngineOptions, PathSpec):
    force: float = Field(..., gt=0.0, le=LIMITS.max_force_N, description="Insertion force f_a, N.")
    trace_every: float = Field(0.01, ge=1e-3, le=1.0, description="Playback trace interval, s.")
    check_path: bool = Field(True, description="Require start on the nostril and end on the target ellipse.")


class OptimizeParams(EngineOptions):
    force: float = Field(0.08, gt=0.0, le=LIMITS.max_force_N, description="Fixed insertion force, N.")
    starts: int = Field(1, ge=1, le=LIMITS.max_starts, description="Multi-start count k.")
    seed: int = Field(0, ge=0, le=2**32 - 1)
    max_evaluations: int = Field(300, ge=10, le=LIMITS.max_evaluations, description="Per start.")
    rhobeg: float = Field(0.3, gt=0.0, le=1.0, description="Initial COBYLA step, in-disk units.")
    initial: PathSpec | None = Field(None, description="Optional first start (else the ellipse centres).")
    forces: list[Annotated[float, Field(gt=0.0, le=LIMITS.max_force_N)]] | None = Field(
        None, max_length=32, description="Optimise once per force and tabulate (overrides force)."
    )
    tol: float = Field(
        1e-3,
        gt=0.0,
        le=0.5,
        description="Final COBYLA trust-region radius (stopping accuracy), in-disk units.",
    )
    log_objective: bool = Field(
        True, description="COBYLA minimises log10(objective) (same minimiser, tames the 1000 penalty)."
    )


class SweepParams(EngineOptions):
    samples: int = Field(4000, ge=1, le=LIMITS.max_samples)
    force_min: float = Field(0.001, gt=0.0, le=LIMITS.max_force_N)
    force_max: float = Field(0.2, gt=0.0, le=LIMITS.max_force_N)
    bins: int = Field(10, ge=1, le=100)
    seed: int = Field(0, ge=0, le=2**32 - 1)

    @model_validator(mode="after")
    def _range(self):
        if self.force_max <= self.force_min:
            raise ValueError("force_max: must be greater than force_min")
        return self


class PerturbParams(EngineOptions):
    force: float = Field(0.08, gt=0.0, le=LIMITS.max_force_N)
    center: PathSpec | None = Field(None, description="(s*, e*); default: optimise first.")
    grid: int = Field(80, ge=2, le=LIMITS.max_grid, description="Points per axis (grid x grid).")
    modes: list[Literal["rotate_start", "rotate_end", "translate"]] = Field(
        default_factory=lambda: ["rotate_start", "rotate_end", "translate"], min_length=1, max_length=3
    )
    span_deg: float = Field(3.0, gt=0.0, le=30.0, description="Half-range of the rotations, deg.")
    span_mm: float = Field(3.0, gt=0.0, le=20.0, description="Half-range of the translation, mm.")
    seed: int = Field(0, ge=0, le=2**32 - 1)


class SpansParams(EngineOptions):
    samples: int = Field(4000, ge=1, le=LIMITS.max_samples)
    thresholds: list[Annotated[float, Field(gt=0.0, le=LIMITS.max_force_N)]] = Field(
        default_factory=lambda: [0.015, 0.025, 0.05],
        min_length=1,
        max_length=8,
        description="Force upper bounds f_a <= t of the successful-trajectory hulls, N.",
    )
    optimized: list[PathSpec] = Field(
        default_factory=list, max_length=64, description="Optimised paths whose hull is drawn too."
    )
    seed: int = Field(0, ge=0, le=2**32 - 1)
    force_min: float = Field(0.001, gt=0.0, le=LIMITS.max_force_N, description="Lowest sampled force, N.")
    force_max: float | None = Field(
        None,
        gt=0.0,
        le=LIMITS.max_force_N,
        description="Highest sampled force, N (default: the largest threshold).",
    )

    @model_validator(mode="after")
    def _force_range(self):
        top = self.force_max if self.force_max is not None else max(self.thresholds)
        if top <= self.force_min:
            raise ValueError("force_max: must be greater than force_min (default: the largest threshold)")
        return self


JOB_MODELS: dict[str, type[_Model]] = {
    "simulate": SimulateParams,
    "optimize": OptimizeParams,
    "sweep": SweepParams,
    "perturb": PerturbParams,
    "spans": SpansParams,
}
