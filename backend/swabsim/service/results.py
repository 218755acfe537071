"""Result artifacts on disk: ``<data_dir>/results/<job id>/<run id>/`` holds ``arrays.npz``,
``figures/<name>.png`` and ``files/<name>``, each written atomically (temporary file, fsync,
rename) with its SHA-256 recorded in the job's manifest; every read checks the hash.

A run writes into its own folder, and only the run that owns the job commits its manifest, so a
re-run (after a crash or a restart) never mixes files with an earlier one, and writing a result
twice is harmless. Names come from the job code, never from a request, and are checked against a
strict pattern; the API serves only names listed in the manifest.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..studies.output import jsonable

__all__ = [
    "TRACE_FILES",
    "ArtifactIntegrityError",
    "atomic_write",
    "discard_run",
    "jsonable",
    "prune_runs",
    "read_artifact",
    "write_results",
]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
TRACE_FILES = ("trace.json",)


class ArtifactIntegrityError(RuntimeError):
    """A stored artifact is missing or its SHA-256 does not match the manifest."""


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise ValueError(f"artifact name {name!r} is not allowed (letters, digits, '_', '.', '-')")
    return name


def atomic_write(path: Path, data: bytes) -> dict:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_results(results_dir: Path, job_id: str, run_id: str, output) -> dict:
    """Write a :class:`~swabsim.studies.kinds.JobOutput`'s arrays, figures and files; returns the
    manifest (relative paths, sizes, SHA-256) to store with the job."""
    run_dir = Path(results_dir) / job_id / run_id
    manifest: dict[str, Any] = {"run": run_id, "arrays": None, "figures": {}, "files": {}, "trace": None}
    if output.arrays:
        names = [_check_name(n) for n in output.arrays]
        buf = io.BytesIO()
        np.savez(buf, **{n: np.asarray(a) for n, a in output.arrays.items()})
        manifest["arrays"] = {
            "file": "arrays.npz",
            "names": names,
            **atomic_write(run_dir / "arrays.npz", buf.getvalue()),
        }
    for name, png in (output.figures or {}).items():
        key = _check_name(name.removesuffix(".png"))
        rel = f"figures/{key}.png"
        manifest["figures"][key] = {"file": rel, **atomic_write(run_dir / rel, bytes(png))}
    for name, data in (output.files or {}).items():
        key = _check_name(name)
        rel = f"files/{key}"
        manifest["files"][key] = {"file": rel, **atomic_write(run_dir / rel, bytes(data))}
        if key in TRACE_FILES and manifest["trace"] is None:
            manifest["trace"] = key
    atomic_write(run_dir / "manifest.json", json.dumps(manifest, indent=1).encode())
    for d in {run_dir, run_dir / "figures", run_dir / "files"}:
        if d.exists():
            _fsync_dir(d)
    return manifest


def _entry(manifest: dict, section: str, name: str | None) -> dict | None:
    if section == "arrays":
        return manifest.get("arrays")
    return (manifest.get(section) or {}).get(name)


def read_artifact(
    results_dir: Path, job_id: str, manifest: dict, section: str, name: str | None = None
) -> bytes | None:
    """The bytes of one artifact after checking its SHA-256; None if the manifest has no such entry.
    Raises :class:`ArtifactIntegrityError` if the file is missing or altered."""
    entry = _entry(manifest, section, name)
    if entry is None:
        return None
    path = Path(results_dir) / job_id / manifest["run"] / entry["file"]
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ArtifactIntegrityError(
            f"result file {section}/{name or ''} of job {job_id} is missing ({exc.strerror})"
        ) from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry["sha256"]:
        raise ArtifactIntegrityError(
            f"result file {section}/{name or entry['file']} of job {job_id} failed its integrity check "
            f"(sha256 {digest[:12]}... != recorded {entry['sha256'][:12]}...)"
        )
    return data


def prune_runs(results_dir: Path, job_id: str, keep: str | None) -> None:
    """Remove the folders of runs other than ``keep`` (superseded or crashed runs)."""
    root = Path(results_dir) / job_id
    if not root.is_dir():
        return
    for child in root.iterdir():
        if child.is_dir() and child.name != keep:
            shutil.rmtree(child, ignore_errors=True)


def discard_run(results_dir: Path, job_id: str, run_id: str) -> None:
    """Remove the folder of a run whose result was not committed."""
    shutil.rmtree(Path(results_dir) / job_id / run_id, ignore_errors=True)
