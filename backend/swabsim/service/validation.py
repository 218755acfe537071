"""Checks of a job's parameters that need the anatomy, done in the API before the job is stored.
They are the CLI's checks (:func:`swabsim.studies.kinds.check_job`: the anatomy exists and has the
field, the swab fits its nostril, every insertion line starts on the nostril ellipse and ends on the
target ellipse unless ``check_path`` is false); each failure becomes a :class:`FieldError` whose
location names the field (``anatomy``, ``start``, ``initial.end``, ``optimized.2.start``,
``swab_radius``, ...)."""

from __future__ import annotations

from collections.abc import Callable

from pydantic import BaseModel

from ..anatomy import UnknownAnatomyError, get_anatomy
from ..studies.kinds import JobInputError, check_job
from .api.errors import FieldError

__all__ = ["HOOKS", "load_anatomy", "validate_job"]

#: further checks run after these, in order: ``hook(kind, params)`` raises FieldError to refuse a job
#: (e.g. the service's admission control)
HOOKS: list[Callable[[str, BaseModel], None]] = []


def load_anatomy(name: str, loc: tuple = ("body", "anatomy")):
    try:
        return get_anatomy(name)
    except UnknownAnatomyError as exc:
        raise FieldError(loc, str(exc)) from None


def validate_job(kind: str, params: BaseModel) -> None:
    """Raises FieldError for an unknown anatomy, a field it lacks, a swab that does not fit its
    nostril, or a line outside the ellipses (when the kind's parameters check paths)."""
    try:
        check_job(kind, params)
    except JobInputError as exc:
        raise FieldError(("body", *exc.loc), exc.message) from None
    for hook in HOOKS:
        hook(kind, params)
