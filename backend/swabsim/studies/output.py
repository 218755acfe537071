"""What every study records about how it was made, and writing a study's output to a folder.

Provenance (``summary["provenance"]``): the job kind, its seed and full parameters, the anatomy's
name and hash, the software versions and the UTC time. The anatomy hash is the metadata's
``mesh_sha256`` when the anatomy has one (meshed anatomies), otherwise the SHA-256 of its canonical
metadata JSON (analytic anatomies); ``anatomy_hash_source`` says which.

Folder layout written by :func:`write_output` (the CLI's ``--out DIR``; the service stores the same
:class:`~swabsim.studies.kinds.JobOutput` with its own writer)::

    DIR/summary.json      the JSON summary (the ``--json`` document)
    DIR/arrays.npz        named arrays
    DIR/figures/NAME.png  figures
    DIR/files/NAME        other artifacts (hull meshes .stl / .glb, ...)
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib.metadata
import io
import json
import math
import platform
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .kinds import JobOutput

__all__ = ["anatomy_hash", "jsonable", "provenance", "write_output"]


def jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars/arrays converted, non-finite floats -> None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def anatomy_hash(anatomy) -> tuple[str, str]:
    """(sha256 hex, source) of an anatomy: ``mesh_sha256`` from its metadata, else of the metadata."""
    meta = anatomy.metadata
    if meta.get("mesh_sha256"):
        return str(meta["mesh_sha256"]), "mesh_sha256"
    text = json.dumps(jsonable(meta), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest(), "metadata"


def provenance(kind: str, p, anatomy, **extra) -> dict:
    """The provenance block of a study summary (see the module docstring)."""
    sha, source = anatomy_hash(anatomy)
    return {
        "kind": kind,
        "seed": getattr(p, "seed", None),
        "params": jsonable(p.model_dump(mode="json")),
        "anatomy": anatomy.name,
        "anatomy_sha256": sha,
        "anatomy_hash_source": source,
        "field": p.field or anatomy.default_field,
        "swabsim_version": __version__,
        "numpy_version": np.__version__,
        "scipy_version": importlib.metadata.version("scipy"),
        "python_version": platform.python_version(),
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        **extra,
    }


def write_output(out: JobOutput, folder: str | Path) -> list[Path]:
    """Write a job's output into ``folder`` (created); returns the paths written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    path = folder / "summary.json"
    path.write_text(json.dumps(jsonable(out.summary), indent=2) + "\n")
    written.append(path)
    if out.arrays:
        buf = io.BytesIO()
        np.savez_compressed(buf, **out.arrays)
        path = folder / "arrays.npz"
        path.write_bytes(buf.getvalue())
        written.append(path)
    for sub, items, suffix in (("figures", out.figures, ".png"), ("files", out.files, "")):
        if not items:
            continue
        (folder / sub).mkdir(exist_ok=True)
        for name, data in items.items():
            fname = name if (not suffix or name.endswith(suffix)) else name + suffix
            path = folder / sub / fname
            path.write_bytes(data)
            written.append(path)
    return written
