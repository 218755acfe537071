"""Admission control of the shared service: what a job will cost, whom it belongs to, and whether it
may be queued now.

- :func:`estimate_cost` is a pure function of (kind, validated parameters): the insertions the job
  will simulate (a study counts every one of its parts) times the integrator steps of each
  (``ceil(time_limit / dt)``, times the sub-steps of its fastest push, ``max_step_travel``). It is recorded with the job (``cost`` in its record) and refused over
  ``SWABSIM_MAX_JOB_COST`` with a 422 that names the field which makes the job large.
- :func:`admit_and_create` is the one call of the submit route: cost check, then the queue limits
  (``SWABSIM_MAX_QUEUED_PER_TOKEN`` for the caller, ``SWABSIM_MAX_QUEUED`` overall: 429 with
  ``Retry-After``, nothing stored), then the insert, in one conditional statement so that concurrent
  submits cannot overshoot a limit.
- interactive kinds (the job-kind table's ``interactive``, and :data:`INTERACTIVE_KINDS`) go ahead of
  studies on the worker pool (see :mod:`.executor`).
- The caller's token name travels in a context variable set by the app-wide token check
  (:func:`current_owner`).
"""

from __future__ import annotations

import contextvars
import math
import threading
from dataclasses import dataclass
from typing import Any

from fastapi import HTTPException, status

from ..physics import SwabParams
from ..physics.controllers import Controller
from ..physics.simulate import MAX_STEP_TRAVEL as PRESET_TRAVEL
from ..physics.simulate import substeps
from ..studies import kinds
from ..studies.params import (
    CONTROLLER,
    DT,
    LIMITS,
    SPEED,
    SWAB_RADIUS,
    TIME_LIMIT,
    OptimizeParams,
    PerturbParams,
    SweepParams,
)
from . import crud
from .api.errors import FieldError

__all__ = [
    "DEFAULT_MAX_JOB_COST",
    "DEFAULT_MAX_QUEUED",
    "DEFAULT_MAX_QUEUED_PER_TOKEN",
    "INTERACTIVE_KINDS",
    "RETRY_AFTER_S",
    "JobCost",
    "admit_and_create",
    "check_cost",
    "current_owner",
    "estimate_cost",
    "is_interactive",
    "owner_filter",
    "set_owner",
    "visible",
]

#: the largest job (insertion-steps) the API accepts by default: 200 million. The README's examples
#: and the default studies fit (a 4000-sample sweep at 7 s / 1 ms: 2.8e7; the default 80 x 80 x 3
#: perturbation grid with its optimisation: 1.37e8); a 100,000-sample sweep (7e8) does not.
DEFAULT_MAX_JOB_COST = 200_000_000
DEFAULT_MAX_QUEUED_PER_TOKEN = 200
DEFAULT_MAX_QUEUED = 1000
RETRY_AFTER_S = 10

#: kinds outside the job-kind table that a person waits for (the table's own say ``interactive``):
#: dispatched at once and ahead of studies
INTERACTIVE_KINDS = frozenset({"clearance"})


def _default(model, name: str):
    return model.model_fields[name].get_default(call_default_factory=True)


# defaults of the fields a cost depends on (the models' defaults), to tell which field makes a job large
_DEFAULTS = {
    "samples": _default(SweepParams, "samples"),
    "grid": _default(PerturbParams, "grid"),
    "starts": _default(OptimizeParams, "starts"),
    "max_evaluations": _default(OptimizeParams, "max_evaluations"),
    "forces": 1,
    "optimized": 1,
    "modes": len(_default(PerturbParams, "modes")),
    "time_limit": TIME_LIMIT.default,
    "dt": DT.default,
}
#: perturb without a center optimises first with the defaults
_PERTURB_CENTER_EVALUATIONS = _DEFAULTS["max_evaluations"]

_owner: contextvars.ContextVar[str | None] = contextvars.ContextVar("swabsim_owner", default=None)
_restricted: contextvars.ContextVar[bool] = contextvars.ContextVar("swabsim_restricted", default=False)


def current_owner() -> str | None:
    """The name of the token of the request being served (None: no token configured or sent)."""
    return _owner.get()


def set_owner(name: str | None, restricted: bool = False) -> None:
    """Set by the app-wide token check. ``restricted`` (named tokens): the caller sees only its own
    jobs."""
    _owner.set(name)
    _restricted.set(restricted)


def visible(row: dict | None) -> dict | None:
    """The job row if the caller may see it: with named tokens only its own (another token's job is
    answered 404, as if it did not exist); otherwise every job."""
    if row is None or not _restricted.get():
        return row
    return row if row.get("owner") == _owner.get() else None


def owner_filter() -> str | None:
    """The owner to filter job lists by: the caller's token with named tokens, else None (all)."""
    return _owner.get() if _restricted.get() else None


def is_interactive(kind: str) -> bool:
    """The job-kind table's ``interactive`` (swabsim.studies.kinds), or :data:`INTERACTIVE_KINDS`."""
    table = kinds.load()
    return table[kind].interactive if kind in table else kind in INTERACTIVE_KINDS


@dataclass(frozen=True)
class JobCost:
    """insertions x steps. ``factors``: (field, value, exponent) of every field the cost grows with."""

    insertions: int
    steps: int
    factors: tuple[tuple[str, float, float], ...] = ()

    @property
    def total(self) -> int:
        return int(self.insertions) * int(self.steps)

    def to_json(self) -> dict[str, int]:
        return {"insertions": int(self.insertions), "steps": int(self.steps), "insertion_steps": self.total}

    def dominant(self) -> tuple[str, float, float]:
        """The field furthest above its default (value / default, raised to its exponent)."""
        best = ("samples", 1.0, 1.0)
        ratio = -math.inf
        for name, value, exp in self.factors:
            d = _DEFAULTS.get(name, 1.0)
            r = (value / d) ** exp if value > 0 and d > 0 else 0.0
            if r > ratio:
                best, ratio = (name, value, exp), r
        return best


def _get(params: Any, name: str, default=None):
    if isinstance(params, dict):
        return params.get(name, default)
    return getattr(params, name, default)


def _substeps(params: Any, dt: float) -> int:
    """The sub-steps of the job's fastest push: the engine's own rule
    (:func:`swabsim.physics.simulate.substeps`, a push faster than max_step_travel swab radii per
    step runs at dt / k) at its largest force, with its swab and controller."""
    travel = _get(params, "max_step_travel")
    if travel is None:  # the tissue preset's
        travel = PRESET_TRAVEL.get(_get(params, "tissue") or "paper", min(PRESET_TRAVEL.values()))
    if dt <= 0:
        return 1
    forces = [_get(params, n) for n in ("force", "force_max")] + list(_get(params, "forces") or ())
    fmax = max([float(f) for f in forces if f is not None] or [LIMITS.max_force_N])
    swab = SwabParams(radius=float(_get(params, "swab_radius", None) or SWAB_RADIUS.default))
    controller = Controller(
        kind=_get(params, "controller", None) or CONTROLLER.default,
        speed=float(_get(params, "speed", None) or SPEED.default),
        force_limit=_get(params, "force_limit", None),
    )
    return int(substeps([fmax], swab, controller, dt, float(travel))[0])


def estimate_cost(kind: str, params: Any) -> JobCost:
    """insertions x integrator steps of a job of ``kind`` with ``params`` (a validated model or its
    dict). Pure: no anatomy, no store. Kinds without dynamics (``clearance``, ``import``) cost their
    line count x 1 step."""
    time_limit = float(_get(params, "time_limit", 0.0) or 0.0)
    dt = float(_get(params, "dt", 0.0) or 0.0)
    steps = max(1, math.ceil(time_limit / dt - 1e-9)) if time_limit > 0 and dt > 0 else 1
    steps *= _substeps(params, dt)
    step_factors: tuple = (("time_limit", time_limit, 1.0), ("dt", dt, -1.0)) if dt > 0 else ()
    if kind == "simulate":
        return JobCost(1, steps, step_factors)
    if kind == "optimize":
        forces = _get(params, "forces")
        n_forces = len(forces) if forces else 1
        starts = int(_get(params, "starts", 1) or 1)
        evals = int(_get(params, "max_evaluations", _DEFAULTS["max_evaluations"]))
        return JobCost(
            n_forces * starts * evals,
            steps,
            (("starts", starts, 1.0), ("max_evaluations", evals, 1.0), ("forces", n_forces, 1.0))
            + step_factors,
        )
    if kind == "sweep":
        n = int(_get(params, "samples", _DEFAULTS["samples"]))
        return JobCost(n, steps, (("samples", n, 1.0),) + step_factors)
    if kind == "spans":
        n = int(_get(params, "samples", _DEFAULTS["samples"]))
        opt = len(_get(params, "optimized", None) or ())
        return JobCost(n + opt, steps, (("samples", n, 1.0), ("optimized", opt, 1.0)) + step_factors)
    if kind == "perturb":
        g = int(_get(params, "grid", _DEFAULTS["grid"]))
        modes = len(set(_get(params, "modes", None) or ("rotate_start", "rotate_end", "translate")))
        first = _PERTURB_CENTER_EVALUATIONS if _get(params, "center") is None else 0
        return JobCost(
            modes * g * g + 1 + first, steps, (("grid", g, 2.0), ("modes", modes, 1.0)) + step_factors
        )
    lines = _get(params, "lines")
    n = len(lines) if isinstance(lines, (list, tuple)) else int(_get(params, "samples", 1) or 1)
    return JobCost(max(1, n), steps, step_factors)


def _largest_allowed(cost: JobCost, field: str, value: float, exp: float, limit: int) -> str:
    scale = limit / max(cost.total, 1)
    if exp < 0:  # dt: the cost falls as it grows
        return f"dt >= {value / scale:.3g} s"
    top = value * scale ** (1.0 / exp)
    unit = " s" if field == "time_limit" else ""
    if field == "time_limit":
        return f"time_limit <= {top:.3g}{unit}"
    return f"{field} <= {max(0, math.floor(top))}"


def check_cost(kind: str, params: Any, limit: int) -> JobCost:
    """The job's cost; raises :class:`FieldError` (422) naming the field that makes it large when
    the cost is over ``limit`` insertion-steps."""
    cost = estimate_cost(kind, params)
    if limit > 0 and cost.total > limit:
        field, value, exp = cost.dominant()
        k = _substeps(params, float(_get(params, "dt", 0.0) or 0.0))
        sub = f" (its fastest push at dt / {k}: max_step_travel)" if k > 1 else ""
        raise FieldError(
            ("body", field),
            f"{field}: the job would simulate {cost.insertions} insertions x {cost.steps} steps{sub} = "
            f"{cost.total:.3g} insertion-steps, over the limit SWABSIM_MAX_JOB_COST={limit:.3g} "
            f"[le={limit}]; about {_largest_allowed(cost, field, value, exp, limit)} fits",
            type_="job_too_large",
        )
    return cost


_admit_lock = threading.Lock()


def _too_many(scope: str, n: int, limit: int, variable: str) -> HTTPException:
    return HTTPException(
        status.HTTP_429_TOO_MANY_REQUESTS,
        detail=(
            f"queue full: {n} unfinished jobs {scope}, the limit is {variable}={limit}; nothing was "
            f"stored: retry after {RETRY_AFTER_S} s or cancel a job"
        ),
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )


def admit_and_create(state, kind: str, params) -> dict:
    """The submit route's hook: check the cost and the queue limits, then store the job (queued,
    with its cost and owner). Raises FieldError (422) or HTTPException 429; nothing is stored then."""
    cfg = state.config
    cost = check_cost(kind, params, cfg.max_job_cost)
    owner = current_owner()
    body = params.model_dump(mode="json") if hasattr(params, "model_dump") else dict(params)
    with _admit_lock:  # one API process: no two admissions interleave their count and insert
        row, refused = crud.create_job_bounded(
            state.engine,
            kind,
            body,
            owner=owner,
            cost=cost.to_json(),
            max_per_owner=cfg.max_queued_per_token,
            max_total=cfg.max_queued,
        )
    if row is None:
        scope, n = refused
        if scope == "owner":
            raise _too_many(
                f"for token {owner!r}" if owner else "for this client",
                n,
                cfg.max_queued_per_token,
                "SWABSIM_MAX_QUEUED_PER_TOKEN",
            )
        raise _too_many("on the server", n, cfg.max_queued, "SWABSIM_MAX_QUEUED")
    return row
