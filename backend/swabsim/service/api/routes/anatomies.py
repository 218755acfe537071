"""``/api/v1/anatomies``: list, metadata, mesh (STL or GLB), ray picking on the nostril/target
ellipses, rigid-line clearance, and upload-and-import (which runs the import pipeline as a job)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import trimesh
from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from .... import anatomy
from ....studies.params import Vec3
from ... import crud
from ...importer import (
    VOLUME_FORMATS,
    ImportParams,
    UploadRefused,
    check_stl_vertices,
    sniff_upload,
    validate_surface,
    validate_volume,
)
from ...models import JobPublic
from ...results import atomic_write, jsonable
from ...validation import load_anatomy
from ..deps import ConfigDep, StateDep
from ..errors import FieldError, error_responses

router = APIRouter(prefix="/anatomies", tags=["anatomies"])
log = logging.getLogger(__name__)

_Comp = Annotated[float, Field(ge=-1e3, le=1e3)]
Direction = tuple[_Comp, _Comp, _Comp]
AnatomyName = Annotated[str, PathParam(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class AnatomySummary(BaseModel):
    name: str
    kind: str | None = Field(None, description="analytic, phantom, built, imported, ...")
    provenance: str | None = None
    has_mesh: bool


class PickRequest(_Body):
    origin: Vec3 = Field(description="Ray origin, m (anatomy frame).")
    direction: Direction = Field(description="Ray direction (any non-zero length).")
    ellipse: Literal["nostril", "target"] = Field(description="Which ellipse's plane the ray is cast on.")


class PickResponse(BaseModel):
    ellipse: Literal["nostril", "target"]
    point: list[float] = Field(description="The picked point, inside the ellipse, m (3,).")
    uv: list[float] = Field(description="Its in-disk coordinates (2,), |uv| <= 1.")
    hit: list[float] = Field(description="Where the ray meets the plane, before projection, m (3,).")
    inside: bool = Field(description="Whether the ray's hit was already inside the ellipse.")
    distance: float = Field(description="Ray parameter of the hit, in units of |direction|.")


class ClearanceRequest(_Body):
    start: Vec3 = Field(description="Line start, m.")
    end: Vec3 = Field(description="Line end, m.")
    radius: float = Field(1e-3, gt=0.0, lt=0.01, description="Swab radius, m.")


def _anatomy_or_404(name: str):
    try:
        return load_anatomy(name, loc=("path", "name"))
    except FieldError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=exc.message) from None


@router.get("", summary="List the anatomies")
def list_anatomies() -> list[AnatomySummary]:
    out = []
    for n in anatomy.list_anatomies():
        try:
            a = anatomy.get_anatomy(n)
        except Exception as exc:  # one broken stored anatomy must not hide the others
            log.warning("anatomy %s unreadable: %s", n, exc)
            continue
        out.append(
            AnatomySummary(
                name=n,
                kind=a.metadata.get("kind"),
                provenance=a.metadata.get("provenance"),
                has_mesh=a.mesh_path is not None,
            )
        )
    return out


@router.get("/{name}", summary="Anatomy metadata", responses=error_responses(404))
def get_anatomy_metadata(name: AnatomyName) -> dict[str, Any]:
    """Metadata as ``swabsim anatomy show --json``: units, provenance, nostril and target ellipses
    (center, normal, axes, semi_axes in m), palate and septum planes, landmarks, the reached rule."""
    a = _anatomy_or_404(name)
    return {
        **a.metadata,
        "fields": a.field_kinds,
        "default_field": a.default_field,
        "has_mesh": a.mesh_path is not None,
    }


def _glb_bytes(config, mesh_path: str) -> bytes:
    src = open(mesh_path, "rb").read()
    key = hashlib.sha256(src).hexdigest()[:32]
    cached = config.cache_dir / "glb" / f"{key}.glb"
    if cached.exists():
        return cached.read_bytes()
    mesh = trimesh.load(mesh_path, file_type="stl", force="mesh")
    data = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh))
    atomic_write(cached, data)
    return data


@router.get(
    "/{name}/mesh",
    summary="Anatomy surface mesh (STL or GLB)",
    response_class=Response,
    responses=error_responses(404),
)
def get_mesh(
    name: AnatomyName,
    config: ConfigDep,
    format: Annotated[Literal["stl", "glb"], Query(description="stl (binary) or glb")] = "stl",
) -> Response:
    """The tissue surface in the anatomy's frame, metres. Analytic anatomies have no mesh (404)."""
    a = _anatomy_or_404(name)
    if a.mesh_path is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            detail=f"anatomy {name!r} is {a.metadata.get('kind', 'analytic')} and has no mesh",
        )
    if format == "stl":
        return Response(open(a.mesh_path, "rb").read(), media_type="model/stl")
    return Response(_glb_bytes(config, a.mesh_path), media_type="model/gltf-binary")


@router.post(
    "/{name}/pick",
    summary="Pick a point on the nostril or target ellipse with a ray",
    responses=error_responses(401, 404),
)
def pick(name: AnatomyName, body: PickRequest) -> PickResponse:
    """The point where the ray ``origin + t * direction`` (t >= 0) meets the plane of the chosen
    ellipse, projected radially into the ellipse, and its in-disk coordinates."""
    a = _anatomy_or_404(name)
    e = a.nostril if body.ellipse == "nostril" else a.target_ellipse
    o, d = np.asarray(body.origin, float), np.asarray(body.direction, float)
    if not np.linalg.norm(d) > 1e-12:
        raise FieldError(("body", "direction"), "direction: must be a non-zero vector")
    n, c = np.asarray(e.normal, float), np.asarray(e.center, float)
    denom = float(d @ n)
    if abs(denom) < 1e-9 * np.linalg.norm(d):
        raise FieldError(
            ("body", "direction"), f"direction: the ray is parallel to the {body.ellipse} ellipse's plane"
        )
    t = float(((c - o) @ n) / denom)
    if t < 0:
        raise FieldError(
            ("body", "direction"), f"direction: the ray points away from the {body.ellipse} ellipse's plane"
        )
    hit = o + t * d
    uv = e.coords(hit)
    r = float(np.hypot(*uv))
    inside = r <= 1.0
    if not inside:
        uv = uv / r
    return PickResponse(
        ellipse=body.ellipse,
        point=e.point(uv).tolist(),
        uv=[float(uv[0]), float(uv[1])],
        hit=hit.tolist(),
        inside=inside,
        distance=t,
    )


@router.post(
    "/{name}/clearance",
    summary="Clearance of the rigid line start-end",
    responses=error_responses(401, 404),
)
def clearance(name: AnatomyName, body: ClearanceRequest) -> dict[str, Any]:
    """The rigid straight line's clearance from the tissue (the anatomy package's clearance query)."""
    a = _anatomy_or_404(name)
    if np.linalg.norm(np.subtract(body.end, body.start)) < 1e-9:
        raise FieldError(("body", "end"), "end: must differ from start")
    try:
        out = anatomy.clearance(
            a, np.asarray(body.start, float), np.asarray(body.end, float), radius=body.radius
        )
    except ValueError as exc:
        head = str(exc).partition(": ")[0]
        raise FieldError(
            ("body", head if head in ClearanceRequest.model_fields else "end"), str(exc)
        ) from None
    return jsonable(out)


# --- upload and import -------------------------------------------------------------------------

upload_router = APIRouter(prefix="/anatomies", tags=["anatomies"])


@upload_router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Upload a mesh or a label volume and import it (an `import` job)",
    responses=error_responses(401, 413),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        }
    },
)
async def upload_anatomy(
    request: Request,
    config: ConfigDep,
    state: StateDep,
    name: Annotated[str, Query(pattern=r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$", description="New anatomy's name.")],
    format: Annotated[
        Literal["stl", "obj", "ply", "nii", "nii.gz", "nrrd"],
        Query(description="File format: a mesh (stl, obj, ply) or a label volume (nii, nii.gz, nrrd)."),
    ] = "stl",
    units: Annotated[
        Literal["mm", "cm", "m"] | None,
        Query(description="Units of the coordinates (default: guessed from the size)."),
    ] = None,
    scale: Annotated[float, Query(gt=0.0, le=1000.0, allow_inf_nan=False)] = 1.0,
    landmarks: Annotated[
        str | None, Query(max_length=20_000, description="Landmark overrides, JSON.")
    ] = None,
    label: Annotated[
        str | None,
        Query(
            max_length=100,
            pattern=r"^(all|[0-9]+(,[0-9]+)*)$",
            description="Label volumes: the airway's label N, a comma list such as 3,4,5, or all (default 1).",
        ),
    ] = None,
) -> JobPublic:
    """The request body is the mesh file itself (``curl --data-binary @airway.stl
    '.../api/v1/anatomies?name=patient7&units=mm'``), at most ``SWABSIM_MAX_UPLOAD_BYTES``. Empty,
    truncated or archived files, NaN vertices and meshes over the face limit are refused here (4xx);
    the import pipeline then runs on a worker as a job of kind ``import``."""
    if name in await run_in_threadpool(anatomy.list_anatomies):
        raise FieldError(("query", "name"), f"name: an anatomy called {name!r} already exists")
    marks = None
    if landmarks:
        try:
            marks = json.loads(landmarks)
        except json.JSONDecodeError as exc:
            raise FieldError(("query", "landmarks"), f"landmarks: not valid JSON ({exc.msg})") from None
        if not isinstance(marks, dict):
            raise FieldError(("query", "landmarks"), "landmarks: must be a JSON object")
    job_id = crud.new_job_id()
    folder = config.uploads_dir / job_id
    folder.mkdir(parents=True, exist_ok=True)
    dest = folder / f"source.{format}"
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part")
    size, head = 0, b""
    try:
        with os.fdopen(fd, "wb") as fh:
            async for chunk in request.stream():
                size += len(chunk)
                if size > config.max_upload_bytes:
                    raise UploadRefused(
                        "file",
                        f"the upload is over the limit of {config.max_upload_bytes:,} bytes "
                        "(SWABSIM_MAX_UPLOAD_BYTES)",
                        status=413,
                    )
                if len(head) < 4096:
                    head += chunk[: 4096 - len(head)]
                fh.write(chunk)
        sniff_upload(head, size, format)
        if format == "stl":
            await run_in_threadpool(check_stl_vertices, Path(tmp))
        os.replace(tmp, dest)
        if format in VOLUME_FORMATS:
            await run_in_threadpool(validate_volume, dest, label)
        else:
            if label is not None:
                raise UploadRefused("label", "only label volumes (nii, nii.gz, nrrd) take a label")
            await run_in_threadpool(validate_surface, dest, config.max_upload_bytes, units, scale)
    except UploadRefused as exc:
        shutil.rmtree(folder, ignore_errors=True)
        if exc.status == 413:
            raise HTTPException(413, detail=str(exc)) from None
        where = "query" if exc.field in ("units", "scale", "landmarks", "label") else "body"
        raise FieldError((where, exc.field), str(exc)) from None
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    params = ImportParams(
        name=name,
        format=format,
        units=units,
        scale=scale,
        landmarks=marks,
        label=label,
        upload=f"{job_id}/source.{format}",
    )
    row = crud.create_job(state.engine, "import", params.model_dump(mode="json"), job_id=job_id)
    state.executor.submit(job_id)
    log.info("import queued", extra={"job_id": job_id, "bytes": size})
    return JobPublic.from_row(row)
