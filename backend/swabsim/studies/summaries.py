"""Result summary models of the job kinds: the keys of each kind's JSON summary (the ``--json``
document of the CLI, ``GET /api/v1/jobs/{id}/result``), published in ``GET /api/v1/kinds``.

They describe, they do not reshape: every model allows extra keys, so a summary keeps whatever its
study writes (docs/studies.md lists the rest), and the tests validate each kind's real summary
against its model. Every kind that simulates records the tissue, the swab and the controller it ran
with (``tissue``, ``swab``, ``controller``: the engine's values after presets and overrides,
:class:`TissueRecord`, :class:`SwabRecord`, :class:`ControllerRecord`).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "ControllerRecord",
    "OptimizeSummary",
    "PerturbSummary",
    "SimulateSummary",
    "SpansSummary",
    "Summary",
    "SwabRecord",
    "SweepSummary",
    "TissueRecord",
]


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class TissueRecord(_Open):
    """The tissue law a job ran with (``ContactParams`` after the preset and the overrides)."""

    law: str = Field(description="paper or mucosa.")
    friction: float = Field(description="Coulomb mu.")
    scheme: str = Field(description="implicit or explicit contact solve.")
    mucosa_modulus: float | None = Field(description="E_m, Pa (null: the anatomy's map).")
    mucosa_thickness: float | None = Field(description="h, m (null: the anatomy's map).")
    relaxation_time: float = Field(description="s (mucosa law).")
    relaxed_fraction: float
    support_modulus: float = Field(description="Pa (mucosa law).")
    tissue_modulus: float = Field(description="E_t, Pa (paper law).")
    base_length: float = Field(description="l_t, m (paper law).")
    stiffness: float | None = Field(description="lambda override, N/m (paper law).")


class SwabRecord(_Open):
    """The swab a job ran with (``SwabParams``)."""

    radius: float = Field(description="m.")
    youngs_modulus: float = Field(description="Pa.")
    length: float = Field(description="Free length, m.")
    nodes: int


class ControllerRecord(_Open):
    """The controller a job ran with (``physics.controllers.Controller``; docs/controllers.md)."""

    kind: str | None = Field(
        description="constant-force, velocity or admittance (null: compare-controllers, see compared)."
    )
    speed: float = Field(description="m/s (velocity).")
    ramp_time: float = Field(description="s (velocity).")
    force_limit: float | None = Field(description="N (null: the run's force).")
    admittance: list[float] = Field(description="M kg, B N s/m, K N/m (admittance).")
    reference_depth: float | None = Field(description="m (null: the line's length + 5 mm).")
    abort_force: float | None = Field(description="N (null: no abort).")
    detect_rise: float = Field(description="N.")
    detect_window: float = Field(description="s.")
    dwell: float = Field(description="s after the arrival.")


class Summary(_Open):
    """Any kind's summary: whatever the kind writes, plus the run record when it simulates."""

    tissue: TissueRecord | None = None
    swab: SwabRecord | None = None
    controller: ControllerRecord | None = None
    provenance: dict[str, Any] | None = Field(None, description="kind, seed, params, anatomy hash, versions.")


class SimulateSummary(Summary):
    """``swabsim simulate --json``."""

    reached: bool
    time_to_reach_s: float | None
    mean_strain_energy_J: float
    objective: float = Field(description="Mean strain energy when reached, else the 1000 penalty.")
    max_contact_force_N: float
    mean_contact_force_N: float
    max_strain_energy_J: float
    contact_count: int
    contact_steps: int
    steps: int
    wall_time_s: float
    diverged: bool
    start: list[float]
    end: list[float]
    anatomy: str
    field: str
    nodes: int
    dt: float
    time_limit: float
    contact_scheme: str
    max_grasp_force_N: float = Field(description="Largest axial force at the grasp (sensor), N.")
    aborted: bool = Field(description="The grasp force exceeded abort_force and the run stopped.")
    abort_time_s: float | None
    abort_reason: str | None
    arrival_detected_s: float | None = Field(description="When the force detector fired (null: never).")
    start_overlap_mm: float = Field(
        0.0, description="How far the tip's sphere started inside tissue, mm (0: it started clear)."
    )
    stopped_stalled_s: float | None = Field(
        None, description="When the stall stop ended the run (stall_time > 0), s (null: it did not)."
    )


class OptimizeSummary(Summary):
    """``swabsim optimize --json``: the best optimum over the forces, per-run and per-force tables."""

    reached: bool
    objective: float
    mean_strain_energy_J: float
    start: list[float]
    end: list[float]
    force_N: float
    evaluations: int
    runs: list[dict[str, Any]]
    table: list[dict[str, Any]]
    average: dict[str, Any] | None
    energy_range_J: list[float] | None
    wall_time_s: float


class SweepSummary(Summary):
    """``swabsim sweep --json``: success against force per bin (Wilson intervals) and the plateau."""

    samples: int
    success_rate: float
    bins: list[dict[str, Any]]
    plateau_success_rate: float
    force_at_90pct_plateau_N: float | None
    diverged: int
    starts_overlapping: int = Field(
        0, description="Insertions whose tip sphere started partly inside tissue (0 with clear_starts)."
    )
    stalled: int = Field(0, description="Insertions the stall stop ended (0 with stall_time 0, the default).")
    wall_time_s: float
    engine_time_s: float


class PerturbSummary(Summary):
    """``swabsim perturb --json``: the objective grids about (s*, e*)."""

    force_N: float
    center: dict[str, Any]
    modes: dict[str, dict[str, Any]]
    center_optimization: dict[str, Any] | None
    wall_time_s: float
    engine_time_s: float


class SpansSummary(Summary):
    """``swabsim spans --json``: the hulls of the reaching lines per force bound."""

    samples: int
    force_range_N: list[float]
    reached: int
    spans: list[dict[str, Any]]
    glb: str
    wall_time_s: float
    engine_time_s: float
