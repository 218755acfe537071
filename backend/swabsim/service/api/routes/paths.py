"""``/api/v1/paths/resolve``: an insertion line in both forms, two points and start + pitch + yaw."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from ....studies.params import PathSpec
from ....studies.paths import PathError, describe_path, resolve_path
from ...results import jsonable
from ...validation import load_anatomy
from ..errors import FieldError, error_responses

router = APIRouter(prefix="/paths", tags=["paths"])


class PathResolveRequest(PathSpec):
    """A :class:`~swabsim.studies.params.PathSpec` on a named anatomy."""

    anatomy: str = Field("phantom", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")


class PathResolved(BaseModel):
    start: list[float] = Field(description="m (3,)")
    end: list[float] = Field(description="m (3,), on the target ellipse's plane")
    pitch_deg: float = Field(description="Relative to the palate plane; negative = down.")
    yaw_deg: float = Field(description="Relative to the septum plane; positive = toward the septum.")
    offset_mm: float = Field(description="Entry point's distance from the columella, mm.")
    offset_fraction_to_ala: float | None = None
    length_m: float


@router.post(
    "/resolve",
    summary="Resolve a path given as two points or start + pitch + yaw",
    responses=error_responses(401),
)
def resolve(
    body: PathResolveRequest,
    check: Annotated[bool, Query(description="Require start/end on the ellipses (422 otherwise).")] = True,
) -> PathResolved:
    anatomy = load_anatomy(body.anatomy)
    try:
        start, end = resolve_path(anatomy, body, check=check)
    except PathError as exc:
        head = str(exc).partition(": ")[0]
        raise FieldError(("body", head if " " not in head else "start"), str(exc)) from None
    return PathResolved(**jsonable(describe_path(anatomy, start, end)))
