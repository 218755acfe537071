"""Typed, validated parameters of every job kind: the one definition that the CLI, the REST API,
the Dask tasks and the viewer all use. Units are SI (m, N, s, Pa); angles in degrees where named ``_deg``.

**Physical parameters** are defined once, as :class:`Quantity` records in :data:`PARAMETERS` (name,
unit, default, range, and where it goes in the engine). Every model below takes its fields from them
(``FORCE.field(0.08)``), the CLI turns them into flags (``--swab-radius``), ``GET /api/v1/kinds``
publishes them in each kind's JSON schema (``unit``, ``physics``), and
:func:`swabsim.studies.simulate_job.simulation_setup` maps them onto the engine
(``SwabParams``, ``ContactParams.preset``, ``simulate_batch(dt=, time_limit=)``): that function is the
one documented mapping from these names to the physics' names. The defaults themselves are written
once, in :mod:`swabsim.engine_defaults`, which the engine's dataclasses and keywords read too
(``tests/studies/test_params.py`` checks ``SwabParams()``, ``ContactParams()``, ``Controller()`` and
``simulate_batch``'s keywords against the models here).

Each model refuses NaN, infinity, wrong types and out-of-range values with a message that names the
field and the limit (pydantic ``ValidationError``; the API turns it into HTTP 422, the CLI into exit 2).
Checks that need the anatomy (points inside the nostril/target ellipses, known anatomy names, a swab
that fits the nostril) are in :func:`swabsim.studies.kinds.check_job` and happen before any job is
queued.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .. import engine_defaults as D

__all__ = [
    "ABORT_FORCE",
    "ADMITTANCE",
    "CONTACT_SCHEME",
    "CONTROLLER",
    "CONTROLLER_FIELDS",
    "DETECT_RISE",
    "DETECT_WINDOW",
    "DT",
    "DWELL",
    "FORCE",
    "FORCE_LIMIT",
    "FRICTION",
    "LENGTH",
    "LIMITS",
    "MAX_STEP_TRAVEL",
    "MUCOSA_MODULUS",
    "MUCOSA_THICKNESS",
    "NODES",
    "PARAMETERS",
    "RAMP_TIME",
    "REFERENCE_DEPTH",
    "RELAXATION_TIME",
    "SPEED",
    "STALL_TIME",
    "SWAB_MODULUS",
    "SWAB_RADIUS",
    "TIME_LIMIT",
    "TISSUE",
    "EngineOptions",
    "OptimizeParams",
    "PathSpec",
    "PerturbParams",
    "Quantity",
    "SimOptions",
    "SimulateParams",
    "SpansParams",
    "SweepParams",
    "Vec3",
]


class _Limits(BaseModel):
    """Job size limits (one place; the API's docs and errors quote these)."""

    max_samples: int = 100_000
    max_grid: int = 200
    max_time_limit_s: float = 60.0
    max_nodes: int = 200
    min_nodes: int = 5
    min_force_N: float = 0.001
    max_force_N: float = 1.0
    max_coordinate_m: float = 1.0
    max_evaluations: int = 5000
    max_starts: int = 64


LIMITS = _Limits()

_UNSET: Any = object()


@dataclass(frozen=True)
class Quantity:
    """One physical parameter: its name (JSON key and, with dashes, CLI flag), unit, default, range,
    and where the engine takes it (``physics``). ``field()`` makes the pydantic field of a model;
    the unit and the engine target travel in the JSON schema as ``unit`` and ``physics``."""

    name: str
    unit: str
    description: str
    default: Any = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    physics: str = ""

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def limits(self) -> dict[str, float]:
        return {k: v for k in ("ge", "gt", "le", "lt") if (v := getattr(self, k)) is not None}

    def field(self, default: Any = _UNSET, *, description: str | None = None, **kw) -> Any:
        """A ``pydantic.Field`` with this quantity's range, unit and (unless given) default."""
        extra = {"unit": self.unit}
        if self.physics:
            extra["physics"] = self.physics
        text = description or self.description
        if self.unit not in ("", "1"):
            text = f"{text}, {self.unit}."
        elif not text.endswith("."):
            text += "."
        return Field(
            self.default if default is _UNSET else default,
            description=text,
            json_schema_extra=extra,
            **self.limits(),
            **kw,
        )


# --- the physical parameters (swab, tissue, engine, insertion): each defined here, once ---
FORCE = Quantity(
    "force",
    "N",
    "Insertion force f_a (the constant push; the velocity and admittance controllers' force limit "
    "unless force_limit is given)",
    None,
    ge=LIMITS.min_force_N,
    le=LIMITS.max_force_N,
    physics="simulate(f_a) / simulate_batch(forces)",
)
DT = Quantity("dt", "s", "Time step", D.DT, ge=1e-5, le=2e-3, physics="simulate_batch(dt=)")
MAX_STEP_TRAVEL = Quantity(
    "max_step_travel",
    "1",
    "Largest travel of a swab point per step, in swab radii: a faster push runs at dt / k (its force "
    "over alpha_x, or the commanded speed, bounds the travel); 0: every run at dt; null: the tissue "
    "preset's (paper 0.25: its forces <= 0.2 N at dt = 1 ms; mucosa 0.125)",
    None,
    ge=0.0,
    le=100.0,
    physics="simulate_batch(max_step_travel=)",
)
TIME_LIMIT = Quantity(
    "time_limit",
    "s",
    "Time limit of one insertion",
    D.TIME_LIMIT,
    gt=0.0,
    le=LIMITS.max_time_limit_s,
    physics="simulate_batch(time_limit=)",
)
STALL_TIME = Quantity(
    "stall_time",
    "s",
    "Stall stop: end a run whose grasp has not advanced 10 um for this long under a constant push "
    "(mucosa: the tissue's creep left under its load below 10 um) as not arriving, its statistics carried on at their means over the stall; 0: "
    "off (only the exact rest stop). 1 s changed no outcome and no objective of the 4000-line phantom "
    "sweep and halved its time; the response-force means of the rows it ends move (median 0.04 %)",
    D.STALL_TIME,
    ge=0.0,
    le=LIMITS.max_time_limit_s,
    physics="simulate_batch(stall_time=)",
)
NODES = Quantity(
    "nodes", "1", "FEM nodes N", D.NODES, ge=LIMITS.min_nodes, le=LIMITS.max_nodes, physics="SwabParams.nodes"
)
LENGTH = Quantity("length", "m", "Free swab length L", D.LENGTH, ge=0.02, le=0.5, physics="SwabParams.length")
SWAB_RADIUS = Quantity(
    "swab_radius",
    "m",
    "Swab shaft radius r (must also fit the anatomy's nostril ellipse)",
    D.RADIUS,
    gt=0.0,
    le=5e-3,
    physics="SwabParams.radius",
)
SWAB_MODULUS = Quantity(
    "swab_modulus",
    "Pa",
    "Young's modulus E of the swab shaft",
    D.YOUNGS_MODULUS,
    gt=0.0,
    le=1e12,
    physics="SwabParams.youngs_modulus",
)
TISSUE = Quantity(
    "tissue",
    "",
    "Tissue law: paper (the paper's spring field, bit for bit) or mucosa (a viscoelastic layer over a "
    "stiff support)",
    D.TISSUE,
    physics="ContactParams.preset(tissue)",
)
MUCOSA_MODULUS = Quantity(
    "mucosa_modulus",
    "Pa",
    "Mucosa modulus E_m (mucosa law; null: the anatomy's map)",
    None,
    gt=0.0,
    le=1e9,
    physics="ContactParams.mucosa_modulus",
)
MUCOSA_THICKNESS = Quantity(
    "mucosa_thickness",
    "m",
    "Mucosa thickness h (mucosa law; null: the anatomy's map)",
    None,
    gt=0.0,
    le=0.02,
    physics="ContactParams.mucosa_thickness",
)
RELAXATION_TIME = Quantity(
    "relaxation_time",
    "s",
    "Relaxation time of the mucosa's standard linear solid (mucosa law; null: the preset's)",
    None,
    gt=0.0,
    le=1e3,
    physics="ContactParams.relaxation_time",
)
FRICTION = Quantity(
    "friction",
    "1",
    "Coulomb friction coefficient mu (null: the preset's)",
    None,
    ge=0.0,
    le=5.0,
    physics="ContactParams.friction",
)
CONTACT_SCHEME = Quantity(
    "contact_scheme",
    "",
    "implicit: stable linearised penalty (default); explicit: the paper's",
    D.CONTACT_SCHEME,
    physics="ContactParams.scheme",
)

# --- the controller on the grasp (physics/controllers.py; docs/controllers.md) ---
CONTROLLER = Quantity(
    "controller",
    "",
    "What drives the grasp: constant-force (the paper's push, the default), velocity (a speed servo "
    "with a force limit) or admittance (virtual mass, damping and stiffness on the measured force)",
    D.CONTROLLER,
    physics="Controller.kind",
)
SPEED = Quantity(
    "speed",
    "m/s",
    "Commanded insertion speed (velocity controller)",
    D.SPEED,
    gt=0.0,
    le=1.0,
    physics="Controller.speed",
)
RAMP_TIME = Quantity(
    "ramp_time",
    "s",
    "Time the commanded speed ramps up from 0 (velocity controller)",
    D.RAMP_TIME,
    ge=0.0,
    le=10.0,
    physics="Controller.ramp_time",
)
FORCE_LIMIT = Quantity(
    "force_limit",
    "N",
    "Largest force the servo applies (velocity and admittance controllers; null: the run's force)",
    None,
    gt=0.0,
    le=10.0,
    physics="Controller.force_limit",
)
ADMITTANCE = Quantity(
    "admittance",
    "kg, N s/m, N/m",
    "Virtual mass M, damping B and stiffness K of the admittance controller (M,B,K; each > 0)",
    D.ADMITTANCE,
    physics="Controller.admittance",
)
REFERENCE_DEPTH = Quantity(
    "reference_depth",
    "m",
    "Depth the admittance controller tracks (null: the line's length + 5 mm)",
    None,
    gt=0.0,
    le=0.5,
    physics="Controller.reference_depth",
)
ABORT_FORCE = Quantity(
    "abort_force",
    "N",
    "Safety limit: the run stops when the axial force at the grasp exceeds it (null: never)",
    None,
    gt=0.0,
    le=10.0,
    physics="Controller.abort_force",
)
DETECT_RISE = Quantity(
    "detect_rise",
    "N",
    "Arrival detector: the rise of the grasp force that counts as arrival",
    D.DETECT_RISE,
    gt=0.0,
    le=10.0,
    physics="Controller.detect_rise",
)
DETECT_WINDOW = Quantity(
    "detect_window",
    "s",
    "Arrival detector: how long the rise must hold (and the window it is measured against)",
    D.DETECT_WINDOW,
    ge=1e-3,
    le=1.0,
    physics="Controller.detect_window",
)
DWELL = Quantity(
    "dwell",
    "s",
    "Time the controller goes on after the tip reaches the target (the statistics are those at "
    "arrival; the force signal, the detector and the abort see the tip meet the back wall)",
    D.DWELL,
    ge=0.0,
    le=5.0,
    physics="Controller.dwell",
)
#: the controller's fields (Controller's names)
CONTROLLER_FIELDS = (
    "controller",
    "speed",
    "ramp_time",
    "force_limit",
    "admittance",
    "reference_depth",
    "abort_force",
    "detect_rise",
    "detect_window",
    "dwell",
)

#: every physical parameter by name (the CLI, /api/v1/kinds and the docs read this table)
PARAMETERS: dict[str, Quantity] = {
    q.name: q
    for q in (
        FORCE,
        DT,
        MAX_STEP_TRAVEL,
        TIME_LIMIT,
        STALL_TIME,
        NODES,
        LENGTH,
        SWAB_RADIUS,
        SWAB_MODULUS,
        TISSUE,
        MUCOSA_MODULUS,
        MUCOSA_THICKNESS,
        RELAXATION_TIME,
        FRICTION,
        CONTACT_SCHEME,
        CONTROLLER,
        SPEED,
        RAMP_TIME,
        FORCE_LIMIT,
        ADMITTANCE,
        REFERENCE_DEPTH,
        ABORT_FORCE,
        DETECT_RISE,
        DETECT_WINDOW,
        DWELL,
    )
}

Coordinate = Annotated[float, Field(ge=-LIMITS.max_coordinate_m, le=LIMITS.max_coordinate_m)]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]
#: a force in a list (optimize's forces, spans' thresholds): the same range as every force
ForceValue = Annotated[float, FORCE.field(...)]
Seed = Annotated[int, Field(ge=0, le=2**32 - 1, description="Random seed (recorded with the results).")]
#: one of the admittance's M, B, K
Gain = Annotated[float, Field(gt=0.0, le=1e6)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class SimOptions(_Model):
    """Swab, tissue and integrator settings of every kind that simulates (without the anatomy: a
    kind over several anatomies, like ``robust``, takes these and names its anatomies itself)."""

    nodes: int = NODES.field()
    length: float = LENGTH.field()
    dt: float = DT.field()
    max_step_travel: float | None = MAX_STEP_TRAVEL.field()
    time_limit: float = TIME_LIMIT.field()
    stall_time: float = STALL_TIME.field()
    contact_scheme: Literal["implicit", "explicit"] = CONTACT_SCHEME.field()
    tissue: Literal["paper", "mucosa"] = TISSUE.field()
    mucosa_modulus: float | None = MUCOSA_MODULUS.field()
    mucosa_thickness: float | None = MUCOSA_THICKNESS.field()
    relaxation_time: float | None = RELAXATION_TIME.field()
    friction: float | None = FRICTION.field()
    swab_radius: float = SWAB_RADIUS.field()
    swab_modulus: float = SWAB_MODULUS.field()
    controller: Literal["constant-force", "velocity", "admittance"] = CONTROLLER.field()
    speed: float = SPEED.field()
    ramp_time: float = RAMP_TIME.field()
    force_limit: float | None = FORCE_LIMIT.field()
    admittance: tuple[Gain, Gain, Gain] = ADMITTANCE.field()
    reference_depth: float | None = REFERENCE_DEPTH.field()
    abort_force: float | None = ABORT_FORCE.field()
    detect_rise: float = DETECT_RISE.field()
    detect_window: float = DETECT_WINDOW.field()
    dwell: float = DWELL.field()


class _AnatomyOptions(_Model):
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


class EngineOptions(SimOptions, _AnatomyOptions):
    """The anatomy, its collision field, and the swab, tissue and integrator settings (every kind
    that simulates on one anatomy)."""

    @classmethod
    def of(cls, p: SimOptions, **changes) -> EngineOptions:
        """The engine options of any params model (its SimOptions/EngineOptions fields), with
        ``changes`` (e.g. ``anatomy=name`` for one anatomy of a multi-anatomy kind)."""
        mine = {k: getattr(p, k) for k in cls.model_fields if k in type(p).model_fields}
        return cls.model_validate({**mine, **changes})


class PathSpec(_Model):
    """An insertion line: two points, or a start point with clinical pitch and yaw.

    pitch_deg is relative to the palate plane (negative = down); yaw_deg relative to the septum plane
    (positive = toward the septum). With pitch/yaw the end point is where the line meets the target
    ellipse's plane."""

    start: Vec3 = Field(..., description="Tip start point on the nostril ellipse, m.")
    end: Vec3 | None = Field(None, description="Point on the target ellipse, m.")
    pitch_deg: float | None = Field(
        None, ge=-89.0, le=89.0, description="Pitch to the palate plane (- = down)."
    )
    yaw_deg: float | None = Field(
        None, ge=-89.0, le=89.0, description="Yaw to the septum plane (+ = to septum)."
    )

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
    force: float = FORCE.field(...)
    trace_every: float = Field(0.01, ge=1e-3, le=1.0, description="Playback trace interval, s.")
    check_path: bool = Field(True, description="Require start on the nostril and end on the target ellipse.")


class OptimizeParams(EngineOptions):
    force: float = FORCE.field(0.08, description="Fixed insertion force")
    starts: int = Field(1, ge=1, le=LIMITS.max_starts, description="Multi-start count k.")
    seed: Seed = 0
    max_evaluations: int = Field(300, ge=10, le=LIMITS.max_evaluations, description="Per start.")
    rhobeg: float = Field(0.3, gt=0.0, le=1.0, description="Initial COBYLA step, in-disk units.")
    initial: PathSpec | None = Field(None, description="Optional first start (else the ellipse centres).")
    forces: list[ForceValue] | None = Field(
        None, max_length=32, description="Optimise once per force and tabulate (overrides force), N."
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
    samples: int = Field(4000, ge=1, le=LIMITS.max_samples, description="Insertions.")
    force_min: float = FORCE.field(0.001, description="Lowest sampled force")
    force_max: float = FORCE.field(0.2, description="Highest sampled force")
    bins: int = Field(10, ge=1, le=100, description="Equal-width force bins.")
    seed: Seed = 0
    clear_starts: bool = Field(
        False,
        description="Draw again (from the seed's own second stream) every sampled start whose tip sphere "
        "would begin inside tissue (a start near the nostril ellipse's rim); off: the paper's sampling "
        "of the whole ellipse",
    )

    @model_validator(mode="after")
    def _range(self):
        if self.force_max <= self.force_min:
            raise ValueError("force_max: must be greater than force_min")
        return self


class PerturbParams(EngineOptions):
    force: float = FORCE.field(0.08)
    center: PathSpec | None = Field(None, description="(s*, e*); default: optimise first.")
    grid: int = Field(80, ge=2, le=LIMITS.max_grid, description="Points per axis (grid x grid).")
    modes: list[Literal["rotate_start", "rotate_end", "translate"]] = Field(
        default_factory=lambda: ["rotate_start", "rotate_end", "translate"], min_length=1, max_length=3
    )
    span_deg: float = Field(3.0, gt=0.0, le=30.0, description="Half-range of the rotations, deg.")
    span_mm: float = Field(3.0, gt=0.0, le=20.0, description="Half-range of the translation, mm.")
    seed: Seed = 0


class SpansParams(EngineOptions):
    samples: int = Field(4000, ge=1, le=LIMITS.max_samples, description="Insertions.")
    thresholds: list[ForceValue] = Field(
        default_factory=lambda: [0.015, 0.025, 0.05],
        min_length=1,
        max_length=8,
        description="Force upper bounds f_a <= t of the successful-trajectory hulls, N.",
    )
    optimized: list[PathSpec] = Field(
        default_factory=list, max_length=64, description="Optimised paths whose hull is drawn too."
    )
    seed: Seed = 0
    force_min: float = FORCE.field(0.001, description="Lowest sampled force")
    force_max: float | None = FORCE.field(
        None, description="Highest sampled force (default: the largest threshold)"
    )

    @model_validator(mode="after")
    def _force_range(self):
        top = self.force_max if self.force_max is not None else max(self.thresholds)
        if top <= self.force_min:
            raise ValueError("force_max: must be greater than force_min (default: the largest threshold)")
        return self
