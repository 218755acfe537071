"""``/api/v1/jobs/{id}/result...``: the JSON summary and the stored arrays, figures, files and
playback trace of a succeeded job. Every artifact is checked against its SHA-256 on read."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Response, status

from ... import crud
from ...admission import visible
from ...models import JobState
from ...results import read_artifact
from ..deps import ConfigDep, EngineDep
from ..errors import error_responses

router = APIRouter(prefix="/jobs", tags=["results"])

JobId = Annotated[str, Path(min_length=1, max_length=64)]
Name = Annotated[str, Path(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]

_MEDIA = {
    ".json": "application/json",
    ".png": "image/png",
    ".stl": "model/stl",
    ".glb": "model/gltf-binary",
    ".npz": "application/octet-stream",
    ".csv": "text/csv",
    ".txt": "text/plain",
}
_RESP = error_responses(404, 409, 500)


def _succeeded(engine, job_id: str) -> dict:
    row = visible(crud.get_job(engine, job_id))
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no job {job_id!r}")
    if row["state"] != JobState.succeeded.value:
        extra = f": {row['error']}" if row.get("error") else ""
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            detail=f"job {job_id} is {row['state']}; results exist once it has succeeded{extra}",
        )
    return row


def _artifact(config, row: dict, section: str, name: str | None, what: str) -> bytes:
    data = read_artifact(config.results_dir, row["id"], row["artifacts"] or {}, section, name)
    if data is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"job {row['id']} has no {what}")
    return data


@router.get("/{job_id}/result", summary="Result summary (JSON)", responses=_RESP)
def get_result(job_id: JobId, engine: EngineDep) -> dict[str, Any]:
    """The job's JSON summary; for ``simulate``, the keys of ``swabsim simulate --json``."""
    return _succeeded(engine, job_id)["summary"] or {}


@router.get(
    "/{job_id}/result/arrays", summary="Result arrays (NPZ)", response_class=Response, responses=_RESP
)
def get_arrays(job_id: JobId, engine: EngineDep, config: ConfigDep) -> Response:
    row = _succeeded(engine, job_id)
    data = _artifact(config, row, "arrays", None, "arrays")
    return Response(
        data,
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{job_id}.npz"'},
    )


@router.get(
    "/{job_id}/result/figures/{name}",
    summary="A result figure (PNG)",
    response_class=Response,
    responses=_RESP,
)
def get_figure(job_id: JobId, name: Name, engine: EngineDep, config: ConfigDep) -> Response:
    row = _succeeded(engine, job_id)
    key = name.removesuffix(".png")
    return Response(_artifact(config, row, "figures", key, f"figure {name!r}"), media_type="image/png")


@router.get(
    "/{job_id}/result/files/{name}", summary="A result file", response_class=Response, responses=_RESP
)
def get_file(job_id: JobId, name: Name, engine: EngineDep, config: ConfigDep) -> Response:
    row = _succeeded(engine, job_id)
    data = _artifact(config, row, "files", name, f"file {name!r}")
    ext = "." + name.rsplit(".", 1)[-1].lower() if "." in name else ""
    return Response(data, media_type=_MEDIA.get(ext, "application/octet-stream"))


@router.get(
    "/{job_id}/result/trace",
    summary="Playback trace of a simulation (JSON)",
    response_class=Response,
    responses=_RESP,
)
def get_trace(job_id: JobId, engine: EngineDep, config: ConfigDep) -> Response:
    """The simulation's trace: t (F,) s, nodes (F, N, 3) m, contact flags, forces (F, P, 3) N, energy."""
    row = _succeeded(engine, job_id)
    name = (row["artifacts"] or {}).get("trace")
    if not name:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job_id} ({row['kind']}) has no playback trace"
        )
    return Response(_artifact(config, row, "files", name, "trace"), media_type="application/json")
