"""Checks of a job's parameters that need the anatomy, done in the API before the job is stored:
the anatomy exists, and every insertion line starts on the nostril ellipse and ends on the target
ellipse (:func:`swabsim.studies.paths.resolve_path`). Each failure is a :class:`FieldError` whose
location names the field (``anatomy``, ``start``, ``initial.end``, ``optimized.2.start``, ...)."""

from __future__ import annotations

from pydantic import BaseModel

from .api.errors import FieldError

__all__ = ["load_anatomy", "validate_job"]


def load_anatomy(name: str, loc: tuple = ("body", "anatomy")):
    from ..anatomy import UnknownAnatomyError, get_anatomy

    try:
        return get_anatomy(name)
    except UnknownAnatomyError as exc:
        raise FieldError(loc, str(exc)) from None


def _check_path(anatomy, spec, prefix: tuple) -> None:
    from ..studies.paths import PathError, resolve_path

    try:
        resolve_path(anatomy, spec, check=True)
    except PathError as exc:
        text = str(exc)
        head, _, rest = text.partition(": ")
        field = head if rest and " " not in head else "start"
        raise FieldError(("body", *prefix, field), text) from None


def validate_job(kind: str, params: BaseModel) -> None:
    """Raises FieldError for an unknown anatomy or a line outside the ellipses."""
    anatomy = load_anatomy(params.anatomy)
    if kind == "simulate":
        _check_path(anatomy, params, ())
    elif kind == "optimize" and params.initial is not None:
        _check_path(anatomy, params.initial, ("initial",))
    elif kind == "perturb" and params.center is not None:
        _check_path(anatomy, params.center, ("center",))
    elif kind == "spans":
        for i, spec in enumerate(params.optimized):
            _check_path(anatomy, spec, ("optimized", i))
    if params.field is not None and params.field not in anatomy.field_kinds:
        raise FieldError(
            ("body", "field"),
            f"field: anatomy {anatomy.name!r} has no {params.field!r} field "
            f"(has {', '.join(anatomy.field_kinds)})",
        )
