"""The ``import`` job kind: an uploaded mesh becomes a stored anatomy, by the anatomy package's import
pipeline, on a worker. The upload itself (size limit, format sniffing, where it is stored) is
handled by ``POST /api/v1/anatomies``; this module holds the job's parameters, the quick checks done
before queueing, and the job body."""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..anatomy import registry
from ..anatomy.importer import ImportRefused, import_mesh, read_surface, units_factor
from ..anatomy.volume import load_volume, mask_of
from ..studies.runner import JobCancelled, JobOutput

__all__ = [
    "MAX_FACES",
    "UPLOAD_FORMATS",
    "ImportParams",
    "UploadRefused",
    "run_import",
    "sniff_upload",
    "validate_surface",
]

MAX_FACES = 5_000_000
UPLOAD_FORMATS = ("stl", "obj", "ply")
_NAME = r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$"


class UploadRefused(ValueError):
    """An upload that is not an acceptable mesh; ``field`` names what is wrong, ``status`` the code."""

    def __init__(self, field: str, message: str, status: int = 422):
        super().__init__(f"{field}: {message}")
        self.field, self.status = field, status


class ImportParams(BaseModel):
    """What an ``import`` job runs on (set by the server from the upload request)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    name: str = Field(pattern=_NAME, description="Name of the new anatomy.")
    format: Literal["stl", "obj", "ply", "nii", "nii.gz", "nrrd"]
    label: str | None = Field(
        None,
        pattern=r"^(all|[0-9]+(,[0-9]+)*)$",
        max_length=100,
        description="Label volumes: the airway's label N, a comma list (3,4,5) or all (default 1).",
    )
    units: Literal["mm", "cm", "m"] | None = Field(
        None, description="Units of the coordinates; None: guessed."
    )
    scale: float = Field(1.0, gt=0.0, le=1000.0, description="Extra scale factor applied after the units.")
    landmarks: dict[str, Any] | None = Field(
        None, description="Landmark overrides (see `swabsim anatomy import`)."
    )
    upload: str = Field(
        pattern=r"^[0-9a-f]{32}/source\.(stl|obj|ply|nii|nii\.gz|nrrd)$",
        description="Server-side upload key.",
    )


def sniff_upload(head: bytes, size: int, fmt: str, tail_reader=None) -> None:
    """Cheap checks on the first bytes of an upload, before anything is queued: not empty, not an
    archive, and for binary STL a consistent size, a face count under the limit and finite vertices.
    Raises :class:`UploadRefused`."""
    if size == 0:
        raise UploadRefused("file", "the upload is empty")
    if fmt in VOLUME_FORMATS:
        _sniff_volume(head, size, fmt)
        return
    for magic, what in (
        (b"PK\x03\x04", "a ZIP archive"),
        (b"\x1f\x8b", "a gzip file"),
        (b"7z\xbc\xaf", "a 7z archive"),
        (b"BZh", "a bzip2 file"),
        (b"\x28\xb5\x2f\xfd", "a zstd file"),
    ):
        if head.startswith(magic):
            raise UploadRefused(
                "file", f"the upload is {what}, not a {fmt.upper()} mesh; upload the mesh itself"
            )
    if fmt == "stl":
        ascii_like = head[:5].lower() == b"solid" and b"facet" in head[:4096].lower()
        if ascii_like:
            return
        if size < 84:
            raise UploadRefused(
                "file", f"not an STL mesh: {size} bytes is shorter than a binary STL header (84)"
            )
        (n,) = struct.unpack("<I", head[80:84])
        if n == 0:
            raise UploadRefused("file", "the binary STL has no triangles")
        consistent = size == 84 + 50 * n
        if n > MAX_FACES:
            more = "" if consistent else f", and the file's {size:,} bytes do not match that count"
            raise UploadRefused(
                "file",
                f"the binary STL header claims {n:,} triangles, over the limit of {MAX_FACES:,}{more}",
                status=413 if consistent else 422,
            )
        if not consistent:
            raise UploadRefused(
                "file",
                f"truncated or corrupt binary STL: the header says {n:,} triangles "
                f"({84 + 50 * n:,} bytes) but the file has {size:,} bytes",
            )
    elif fmt == "obj":
        text = head[:4096]
        if b"\x00" in text or not re.search(rb"^\s*v\s", text, re.MULTILINE):
            raise UploadRefused("file", "not an OBJ mesh (no 'v x y z' vertex lines at the start)")
    elif fmt == "ply" and not head.startswith(b"ply"):
        raise UploadRefused("file", "not a PLY mesh (it does not start with 'ply')")


VOLUME_FORMATS = ("nii", "nii.gz", "nrrd")


def _sniff_volume(head: bytes, size: int, fmt: str) -> None:
    """Label volumes: NRRD starts with 'NRRD'; NIfTI-1/2 has a 348/540 header size; .nii.gz is gzip."""
    sizes = (348, 540)
    if fmt == "nrrd" and not head.startswith(b"NRRD"):
        raise UploadRefused("file", "not an NRRD volume (it does not start with 'NRRD')")
    if fmt == "nii.gz" and not head.startswith(b"\x1f\x8b"):
        raise UploadRefused("file", "not a gzipped NIfTI volume (.nii.gz must be gzip)")
    if fmt == "nii" and (
        size < 348
        or (struct.unpack("<i", head[:4])[0] not in sizes and struct.unpack(">i", head[:4])[0] not in sizes)
    ):
        raise UploadRefused("file", "not a NIfTI volume (its header size is not 348 or 540)")


def validate_volume(path: Path, label) -> None:
    """A label volume: readable, 3-D, sane spacing, an integer label image, the labels present
    (fast: no surface is built here; the import job does that)."""
    try:
        vol = load_volume(path)
        mask_of(vol, label if label is not None else "1", "the upload")
    except ImportRefused as exc:
        field, _, msg = str(exc).partition(": ")
        raise UploadRefused(field if msg and " " not in field else "file", msg or str(exc)) from None


def validate_surface(path: Path, max_bytes: int, units: str | None = None, scale: float = 1.0) -> None:
    """The anatomy package's reader and checks (steps 1-2 of the import: a readable triangle mesh,
    under the face limit, finite coordinates) and its units rule (the size after ``units`` and
    ``scale``, or the guessed units, must be that of a nasal airway), so that such problems are
    refused at upload instead of failing the import job later."""
    try:
        surf = read_surface(path, max_bytes=max_bytes)
        _check_size(surf, units, scale)
    except ImportRefused as exc:
        field, _, msg = str(exc).partition(": ")
        raise UploadRefused(field if msg and " " not in field else "file", msg or str(exc)) from None


def _check_size(surf, units: str | None, scale: float) -> None:
    """The import's own units and size rule (step 3), on the vertices the faces use."""
    units_factor(surf.vertices[np.unique(surf.faces)], units, scale)


def check_stl_vertices(path: Path) -> None:
    """Binary STL: every vertex finite (NaN or infinite coordinates are refused)."""
    with open(path, "rb") as fh:
        head = fh.read(84)
        if head[:5].lower() == b"solid" and b"facet" in fh.read(4096).lower():
            return
        dt = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        if path.stat().st_size < 84 + dt.itemsize:
            return  # no whole triangle: the reader refuses it (numpy's fromfile fails past the end)
        fh.seek(84)  # a binary STL whose header starts with "solid": its triangles start at byte 84
        recs = np.fromfile(fh, dtype=dt)
    v = recs["v"]
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v).all(axis=(1, 2))).sum())
        raise UploadRefused("file", f"{bad:,} triangles have NaN or infinite vertex coordinates")


def run_import(params: dict, *, data_dir: Path, progress, cancelled):
    """The job body (on a worker): the anatomy package's import of the upload stored under
    ``data_dir/uploads``."""
    p = ImportParams.model_validate(params)
    src = Path(data_dir) / "uploads" / p.upload
    if cancelled():
        raise JobCancelled("import cancelled")
    progress(0.05, "importing")
    extra = {"reader_options": {"label": p.label or "1"}} if p.format in VOLUME_FORMATS else {}
    result = import_mesh(
        src,
        name=p.name,
        units=p.units,
        scale=p.scale,
        landmarks=p.landmarks,
        max_bytes=src.stat().st_size,
        **extra,
    )
    progress(1.0, "imported")
    registry.clear_cache()
    return JobOutput(summary={"name": p.name, "metadata": result.metadata, "report": result.report})
