"""The job-kind table: one :class:`JobKind` per kind (name, parameter model, result summary model, run
function, fan-out, path fields, interactive or study). Everything that lists kinds reads it:

* :func:`swabsim.studies.runner.run_job` (CLI, Dask tasks, tests) runs ``table[name].run``;
* the CLI's flags are generated from ``params`` (``swabsim.cli._kinds``);
* the REST routes ``POST /api/v1/jobs/{kind}``, the ``kind`` filter of ``GET /api/v1/jobs`` and
  ``GET /api/v1/kinds`` (every kind with its JSON schemas, limits and defaults) are built from it;
* :func:`check_job` (the anatomy-level checks of the CLI and the API) walks ``path_fields``;
* the service worker secedes from its thread pool for the kinds with ``fan_out``.

A study module registers its kind with the decorator, in the existing style::

    @kind("sweep", summary=SweepSummary)
    def run_sweep(p: SweepParams, *, progress, cancelled, client=None) -> JobOutput: ...

``params`` defaults to the annotation of the run function's first argument, ``path_fields`` are
found in the model (fields typed ``PathSpec``, ``PathSpec | None`` or ``list[PathSpec]``; the model
itself when it is a ``PathSpec``), ``interactive`` defaults to "the model is one path" and
``fan_out`` to "not interactive". :func:`load` imports every module of this package once, so a new
study module is picked up without being listed anywhere.
"""

from __future__ import annotations

import importlib
import pkgutil
import threading
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from .params import LIMITS, PARAMETERS, EngineOptions, PathSpec, SimOptions
from .paths import PathError, resolve_path
from .starts import CLEAR_MIN_FRACTION, clear_fraction
from .summaries import Summary

__all__ = [
    "JobCancelled",
    "JobInputError",
    "JobKind",
    "JobOutput",
    "check_job",
    "check_swab_fits",
    "describe",
    "get",
    "kind",
    "load",
    "names",
    "path_specs",
]

Runner = Callable[..., Any]

_TABLE: dict[str, JobKind] = {}
_LOCK = threading.Lock()
_LOADED = False


class JobCancelled(Exception):
    """Raised inside a job when its ``cancelled()`` callback turns true."""


@dataclass
class JobOutput:
    """What a job produces.

    summary: JSON-able result (for ``simulate``: the keys of ``swabsim simulate --json``).
    arrays: named numpy arrays (stored together as one NPZ).
    figures: name -> PNG bytes.
    files: name -> other artifacts (hull meshes .stl/.glb, trace .json, ...).
    """

    summary: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    figures: dict[str, bytes] = field(default_factory=dict)
    files: dict[str, bytes] = field(default_factory=dict)


class JobInputError(ValueError):
    """A parameter that the model accepts but the anatomy refuses. ``loc`` is the field's location
    in the parameters (``("start",)``, ``("initial", "end")``, ``("optimized", 2, "start")``); the
    message starts with the field name and says the limit."""

    def __init__(self, loc: tuple, message: str):
        super().__init__(message)
        self.loc = tuple(loc)
        self.message = message


@dataclass(frozen=True)
class JobKind:
    """One row of the job-kind table."""

    name: str
    params: type[BaseModel]
    summary: type[BaseModel]
    run: Runner
    fan_out: bool
    interactive: bool
    path_fields: tuple[str, ...]
    """Fields holding insertion lines: ``""`` (the model itself), ``"initial"``, ``"optimized"`` ..."""
    description: str = ""
    check: Callable[[str, BaseModel], Any] | None = None
    """The kind's own pre-run checks (instead of the one-anatomy checks of :func:`check_job`): raises
    :class:`JobInputError`, or returns ``(field, message)`` for bad input and None otherwise."""

    @property
    def simulates(self) -> bool:
        """Whether the kind runs the engine (takes the swab, tissue and integrator options)."""
        return issubclass(self.params, SimOptions)

    def defaults(self) -> dict[str, Any]:
        out = {}
        for name, f in self.params.model_fields.items():
            if f.is_required():
                continue
            v = f.get_default(call_default_factory=True)
            out[name] = v.model_dump(mode="json") if isinstance(v, BaseModel) else v
        return out

    def limits(self) -> dict[str, dict]:
        """Per scalar field: its unit and range (ge/gt/le/lt) as the model enforces them."""
        schema = self.params.model_json_schema()
        out = {}
        for name, prop in schema.get("properties", {}).items():
            cand = [prop] + list(prop.get("anyOf", []))
            lim = {}
            for c in cand:
                for src, dst in (
                    ("minimum", "ge"),
                    ("exclusiveMinimum", "gt"),
                    ("maximum", "le"),
                    ("exclusiveMaximum", "lt"),
                ):
                    if src in c:
                        lim[dst] = c[src]
                if "enum" in c:
                    lim["choices"] = c["enum"]
            if "unit" in prop:
                lim["unit"] = prop["unit"]
            if lim:
                out[name] = lim
        return out


def _origin_has(tp, target: type) -> bool:
    if tp is target:
        return True
    return any(_origin_has(a, target) for a in typing.get_args(tp))


def _path_fields(model: type[BaseModel]) -> tuple[str, ...]:
    out = [""] if issubclass(model, PathSpec) else []
    for name, f in model.model_fields.items():
        if name not in PathSpec.model_fields and _origin_has(f.annotation, PathSpec):
            out.append(name)
    return tuple(out)


def _annotated_model(fn: Runner) -> type[BaseModel]:
    hints = typing.get_type_hints(fn)
    first = next(iter(fn.__code__.co_varnames[: fn.__code__.co_argcount]), None)
    model = hints.get(first) if first else None
    if not (isinstance(model, type) and issubclass(model, BaseModel)):
        raise TypeError(f"kind {fn.__name__}: give params=Model or annotate the first argument with it")
    return model


def kind(
    name: str,
    *,
    params: type[BaseModel] | None = None,
    summary: type[BaseModel] | None = None,
    fan_out: bool | None = None,
    interactive: bool | None = None,
    description: str | None = None,
    check: Callable[[str, BaseModel], Any] | None = None,
):
    """Register a job kind (a decorator of its run function ``fn(params, *, progress, cancelled,
    client=None) -> JobOutput``); see the module docstring for the defaults. ``check``: the kind's own
    pre-run checks (see :attr:`JobKind.check`)."""

    def deco(fn: Runner) -> Runner:
        model = params or _annotated_model(fn)
        paths = _path_fields(model)
        inter = (paths == ("",)) if interactive is None else bool(interactive)
        doc = description if description is not None else (fn.__doc__ or model.__doc__ or "").strip()
        _TABLE[name] = JobKind(
            name=name,
            params=model,
            summary=summary or Summary,
            run=fn,
            fan_out=(not inter) if fan_out is None else bool(fan_out),
            interactive=inter,
            path_fields=paths,
            description=doc.split("\n\n")[0].replace("\n", " "),
            check=check,
        )
        return fn

    return deco


def load() -> dict[str, JobKind]:
    """The table, after importing every module of this package once (each registers its kinds)."""
    global _LOADED
    if not _LOADED:
        with _LOCK:
            if not _LOADED:
                importlib.import_module(f"{__package__}.simulate_job")  # simulate first in listings
                for info in pkgutil.iter_modules(importlib.import_module(__package__).__path__):
                    if not info.name.startswith("_"):
                        importlib.import_module(f"{__package__}.{info.name}")
                _LOADED = True
    return _TABLE


def get(name: str) -> JobKind:
    table = load()
    if name not in table:
        raise ValueError(f"kind: unknown job kind {name!r}; known: {', '.join(table)}")
    return table[name]


def names() -> tuple[str, ...]:
    return tuple(load())


def path_specs(k: JobKind, params: BaseModel) -> Iterator[tuple[tuple, PathSpec]]:
    """(location, PathSpec) of every insertion line in ``params``."""
    for f in k.path_fields:
        if f == "":
            yield (), params
            continue
        v = getattr(params, f)
        if isinstance(v, PathSpec):
            yield (f,), v
        elif isinstance(v, (list, tuple)):
            for i, spec in enumerate(v):
                if isinstance(spec, PathSpec):
                    yield (f, i), spec


def check_swab_fits(anatomy, radius: float) -> None:
    """A swab of ``radius`` (m) must fit the nostril ellipse: radius < its smallest semi-axis."""
    limit = float(min(anatomy.nostril.semi_axes))
    if not radius < limit:
        raise JobInputError(
            ("swab_radius",),
            f"swab_radius: {radius:g} m does not fit the nostril ellipse of {anatomy.name!r} "
            f"(smallest semi-axis {limit:.6g} m) [lt={limit:.6g}]",
        )


def check_clear_starts(anatomy, params) -> None:
    """With ``clear_starts``, enough of the nostril ellipse must leave the swab's tip clear of tissue
    for the redraws to end (starts.CLEAR_MIN_FRACTION)."""
    frac = clear_fraction(anatomy, anatomy.field(params.field), params.swab_radius)
    if frac < CLEAR_MIN_FRACTION:
        raise JobInputError(
            ("clear_starts",),
            f"clear_starts: only {100 * frac:.2g} % of the nostril ellipse of {anatomy.name!r} leaves a tip "
            f"of swab_radius {params.swab_radius:g} m clear of tissue, at least {100 * CLEAR_MIN_FRACTION:g} "
            f"% needed; use a thinner swab or sample without clear_starts [ge={CLEAR_MIN_FRACTION}]",
        )


def check_job(kind_name: str, params: BaseModel, anatomy=None) -> None:
    """The checks that need the anatomy, for the CLI and the API alike, before anything runs or is
    stored: the anatomy exists, it has the requested field, the swab fits its nostril, and every
    insertion line starts on the nostril ellipse and ends on the target ellipse (skipped when the
    parameters say ``check_path: false``). Raises :class:`JobInputError`."""
    from ..anatomy import UnknownAnatomyError, get_anatomy  # the engine: see the package docstring

    k = get(kind_name)
    if k.check is not None:
        err = k.check(kind_name, params)
        if err is not None:
            raise JobInputError((err[0],), err[1])
        return
    if not isinstance(params, EngineOptions):
        return
    if anatomy is None:
        try:
            anatomy = get_anatomy(params.anatomy)
        except UnknownAnatomyError as exc:
            raise JobInputError(("anatomy",), str(exc)) from None
    if params.field is not None and params.field not in anatomy.field_kinds:
        raise JobInputError(
            ("field",),
            f"field: anatomy {anatomy.name!r} has no {params.field!r} field "
            f"(has {', '.join(anatomy.field_kinds)})",
        )
    check_swab_fits(anatomy, params.swab_radius)
    if getattr(params, "clear_starts", False):
        check_clear_starts(anatomy, params)
    if not getattr(params, "check_path", True):
        return
    for loc, spec in path_specs(k, params):
        try:
            resolve_path(anatomy, spec, check=True)
        except PathError as exc:
            text = str(exc)
            head, _, rest = text.partition(": ")
            field = head if rest and " " not in head else "start"
            raise JobInputError((*loc, field), text) from None


def _jsonable(v):
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def describe() -> dict:
    """The document of ``GET /api/v1/kinds``: every kind with its parameter and summary JSON
    schemas, defaults and limits, and the physical parameters' table."""
    kinds = []
    for k in load().values():
        kinds.append(
            {
                "name": k.name,
                "description": k.description,
                "interactive": k.interactive,
                "fan_out": k.fan_out,
                "simulates": k.simulates,
                "path_fields": list(k.path_fields),
                "defaults": k.defaults(),
                "limits": k.limits(),
                "params_schema": k.params.model_json_schema(),
                "summary_schema": k.summary.model_json_schema(),
            }
        )
    parameters = {
        q.name: {
            "unit": q.unit,
            "default": _jsonable(q.default),
            **q.limits(),
            "description": q.description,
            "physics": q.physics,
            "flag": q.flag,
        }
        for q in PARAMETERS.values()
    }
    return {"kinds": kinds, "parameters": parameters, "limits": LIMITS.model_dump()}
