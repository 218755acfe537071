"""What the import pipeline reads: a reader turns a file into a :class:`SurfaceInput` or refuses it
with an :class:`ImportRefused` that names the problem. The mesh formats (STL, OBJ, PLY) are read here
(trimesh); label volumes by :func:`swabsim.anatomy.volume.read_volume`. The reader table and the
checks on what a reader returns are steps 1-2 of :mod:`swabsim.anatomy.importer`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["ImportRefused", "SurfaceInput", "read_mesh"]


class ImportRefused(ValueError):
    """The file cannot be imported; the message names the problem and the option that would fix it."""


@dataclass
class SurfaceInput:
    """A surface as read: vertices (V, 3) in the file's units, faces (F, 3), and where it came from."""

    vertices: np.ndarray
    faces: np.ndarray
    source: dict = field(default_factory=dict)


def _check_stl(path: Path) -> None:
    """A binary STL's size must match its triangle count (random bytes usually do not)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if head[:5].lower() == b"solid" and b"facet" in head.lower():
        return  # ASCII
    if size < 84:
        raise ImportRefused(
            f"file: {path.name} is not a readable STL mesh ({size} bytes, shorter than a binary STL header)"
        )
    n = int.from_bytes(head[80:84], "little")
    if size != 84 + 50 * n:
        raise ImportRefused(
            f"file: {path.name} is not a readable STL mesh (its header says {n:,} triangles, "
            f"{84 + 50 * n:,} bytes, but the file has {size:,}); truncated or not an STL"
        )


def read_mesh(path: Path, fmt: str, **_options) -> SurfaceInput:
    """A triangle mesh file (``fmt``: stl, obj or ply), vertices in the file's units."""
    if fmt == "stl":
        _check_stl(path)

    try:
        loaded = trimesh.load(str(path), file_type=fmt, force="mesh", process=False)
    except Exception as exc:
        raise ImportRefused(
            f"file: {path.name} is not a readable {fmt.upper()} mesh ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise ImportRefused(f"file: {path.name} holds no triangle mesh")
    return SurfaceInput(
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
        {"format": fmt},
    )
