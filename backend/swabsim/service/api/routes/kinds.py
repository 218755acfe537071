"""``/api/v1/kinds``: every job kind with its parameter and summary JSON schemas, defaults and limits,
and the physical parameters (unit, default, range, where the engine takes them). Read from the
job-kind table (:mod:`swabsim.studies.kinds`); the viewer takes its limits and defaults from here."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from ....studies import kinds
from ..errors import error_responses

router = APIRouter(prefix="/kinds", tags=["kinds"])


class KindPublic(BaseModel):
    name: str
    description: str
    interactive: bool = Field(description="One insertion (simulate), not a study.")
    fan_out: bool = Field(description="Fans its insertions out over the worker pool.")
    simulates: bool = Field(description="Takes the engine, swab and tissue options.")
    path_fields: list[str] = Field(description='Fields holding insertion lines ("" = the body itself).')
    defaults: dict[str, Any]
    limits: dict[str, dict[str, Any]] = Field(description="Per field: unit, ge/gt/le/lt, choices.")
    params_schema: dict[str, Any] = Field(description="JSON schema of POST /jobs/{kind}'s body.")
    summary_schema: dict[str, Any] = Field(description="JSON schema of GET /jobs/{id}/result.")


class KindsPublic(BaseModel):
    kinds: list[KindPublic]
    parameters: dict[str, dict[str, Any]] = Field(
        description="The physical parameters: unit, default, range, description, engine target, CLI flag."
    )
    limits: dict[str, Any] = Field(description="Job size limits.")


@router.get("", summary="Every job kind with its schemas, defaults and limits")
def list_kinds() -> KindsPublic:
    return KindsPublic.model_validate(kinds.describe())


@router.get("/{name}", summary="One job kind", responses=error_responses(404))
def get_kind(name: str) -> KindPublic:
    for k in kinds.describe()["kinds"]:
        if k["name"] == name:
            return KindPublic.model_validate(k)
    raise HTTPException(
        status.HTTP_404_NOT_FOUND, detail=f"no job kind {name!r}; known: {', '.join(kinds.names())}"
    )
