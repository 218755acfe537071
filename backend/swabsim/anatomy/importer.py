"""The import pipeline: an airway surface file becomes a stored anatomy (and phantom variants too).

Steps (:func:`import_mesh`), each refusing with a message that says what is wrong and which option
fixes it; nothing is stored unless every step succeeds:

1. read: a *reader* per format turns the file into a :class:`SurfaceInput` (vertices, faces, in the
   file's units): STL, OBJ and PLY with trimesh (:mod:`swabsim.anatomy.readers`), label volumes
   (NIfTI, NRRD) by marching cubes (:func:`swabsim.anatomy.volume.read_volume`); :func:`register_reader`
   adds a format;
2. validate: not empty, finite coordinates, within the size and face limits;
3. units: ``--units mm|cm|m`` (or guessed from the size when not given: a nasal airway is 3-30 cm
   long), then ``--scale``; the result must be 3-30 cm across;
4. repair: merge duplicate vertices, drop degenerate and duplicate faces and small loose pieces
   ("specks", under 1 % of the area), make the winding consistent and outward;
5. close openings: fill each open boundary loop (the nostrils, a cut outlet) with a flat fan; the
   filled loops are remembered: nostrils become the nostril ellipses, the others free outlets;
6. landmarks (:mod:`swabsim.anatomy.landmarks`), overridable by a landmarks JSON
   (:mod:`swabsim.anatomy.overrides`), and the clinical frame; the mesh is moved into it;
7. tissue (:mod:`swabsim.anatomy.tissue`) and the collision fields (grid cached by mesh hash).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..settings import get_settings
from . import landmarks as lm
from . import meshops
from .overrides import complete_axes, load_overrides, parse_overrides, to_frame
from .phantom import PhantomParams, generate_phantom
from .readers import ImportRefused, SurfaceInput, read_mesh
from .store import anatomies_dir, check_new_name, grid_of, read_stl, save_anatomy, tissue_of
from .tissue import TissueOptions
from .volume import read_volume

__all__ = [
    "MAX_FACES",
    "READERS",
    "UNIT_FACTORS",
    "ImportRefused",
    "ImportResult",
    "SurfaceInput",
    "build_phantom",
    "clean_staged",
    "import_mesh",
    "import_surface",
    "read_surface",
    "register_reader",
    "units_factor",
]

log = logging.getLogger(__name__)

MAX_FACES = 5_000_000
UNIT_FACTORS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
SIZE_RANGE_M = (0.03, 0.30)  # the largest extent of a nasal airway, after units and scale
SPECK_FRACTION = 0.01


@dataclass
class ImportResult:
    name: str
    path: Path
    metadata: dict
    report: dict


# ----------------------------------------------------------------------------------------------
# readers


READERS: dict[str, Callable[..., SurfaceInput]] = {
    "stl": lambda p, **o: read_mesh(p, "stl", **o),
    "obj": lambda p, **o: read_mesh(p, "obj", **o),
    "ply": lambda p, **o: read_mesh(p, "ply", **o),
    "nii": read_volume,
    "nii.gz": read_volume,
    "nrrd": read_volume,
}


def register_reader(suffix: str, reader: Callable[..., SurfaceInput]) -> None:
    """Add an input format: ``reader(path, **options) -> SurfaceInput`` (vertices in the file's units;
    a label-volume reader returns its marching-cubes surface in mm and sets ``source['units']``)."""
    READERS[suffix.lower().lstrip(".")] = reader


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for suf in sorted(READERS, key=len, reverse=True):
        if name.endswith("." + suf):
            return suf
    raise ImportRefused(
        f"file: {path.name}: unknown format; expected one of {', '.join('.' + s for s in sorted(READERS))}"
    )


def read_surface(path, max_bytes: int | None = None, reader_options: dict | None = None) -> SurfaceInput:
    """Read and validate a surface file (steps 1-2)."""
    path = Path(path)
    if not path.is_file():
        raise ImportRefused(f"file: {path} does not exist or is not a file")
    size = path.stat().st_size
    limit = get_settings().max_upload_bytes if max_bytes is None else max_bytes
    if size == 0:
        raise ImportRefused(f"file: {path.name} is empty")
    if size > limit:
        raise ImportRefused(
            f"file: {path.name} is {size:,} bytes, over the limit of {limit:,} "
            "(SWABSIM_MAX_UPLOAD_BYTES); decimate the mesh first"
        )
    fmt = _suffix(path)
    surf = READERS[fmt](path, **(reader_options or {}))
    v, f = surf.vertices, surf.faces
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ImportRefused(f"file: {path.name} contains no triangles")
    if len(f) > MAX_FACES:
        raise ImportRefused(
            f"file: {path.name} has {len(f):,} triangles, over the limit of {MAX_FACES:,}; "
            "decimate the mesh first"
        )
    if f.min() < 0 or f.max() >= len(v):
        raise ImportRefused(f"file: {path.name} has faces that refer to missing vertices")
    used = np.unique(f)
    if not np.isfinite(v[used]).all():
        bad = int((~np.isfinite(v[f]).all(axis=(1, 2))).sum())
        raise ImportRefused(f"file: {path.name} has {bad:,} triangles with NaN or infinite coordinates")
    if len(f) < 4:
        raise ImportRefused(f"file: {path.name} has {len(f)} triangle(s), which enclose no volume")
    with open(path, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()
    surf.source.update({"file": path.name, "bytes": size, "sha256": digest})
    return surf


# ----------------------------------------------------------------------------------------------
# units and repair


def units_factor(v: np.ndarray, units: str | None, scale: float) -> tuple[float, str, bool]:
    """Step 3's rule: the factor from the file's units to metres for vertices ``v`` (``units`` None:
    guessed from the size), times ``scale``; (factor, units, guessed). Refuses an absurd size."""
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ImportRefused("scale: must be a finite number > 0")
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    if extent <= 0:
        raise ImportRefused("file: all vertices coincide; the mesh has no size")
    guessed = units is None
    if units is None:
        for u, (lo, hi) in (("m", SIZE_RANGE_M), ("cm", (3.0, 30.0)), ("mm", (30.0, 300.0))):
            if lo <= extent * scale <= hi:
                units = u
                break
        else:
            raise ImportRefused(
                f"units: the mesh is {extent:g} units across, which is no nasal airway in m, cm or "
                "mm; give --units and --scale"
            )
    if units not in UNIT_FACTORS:
        raise ImportRefused(f"units: {units!r} is not one of mm, cm, m")
    factor = UNIT_FACTORS[units] * scale
    size = extent * factor
    if not (SIZE_RANGE_M[0] <= size <= SIZE_RANGE_M[1]):
        raise ImportRefused(
            f"units: with {units} x {scale:g} the mesh is {size * 100:.3g} cm across, an absurd size "
            f"for a nasal airway ({SIZE_RANGE_M[0] * 100:g}-{SIZE_RANGE_M[1] * 100:g} cm); "
            "check --units and --scale"
        )
    return factor, units, guessed


def _repair(v: np.ndarray, f: np.ndarray, keep_largest: bool) -> tuple[np.ndarray, np.ndarray, dict]:
    rep: dict = {}
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    q = np.round(v / (extent * 1e-9))
    _, first, inv, _ = meshops.unique_rows(q)
    rep["merged_vertices"] = int(len(v) - len(first))
    v = v[first]
    f = inv.ravel()[f]
    # faces that collapsed to an edge or a point (slivers with three distinct vertices stay: they
    # are part of the surface's topology and manifold3d handles them)
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    rep["degenerate_faces"] = int(degenerate.sum())
    f = f[~degenerate]
    _, keep, _, _ = meshops.unique_rows(np.sort(f, axis=1))
    rep["duplicate_faces"] = int(len(f) - len(keep))
    f = f[np.sort(keep)]
    if len(f) == 0:
        raise ImportRefused("file: every triangle is degenerate; the mesh encloses no volume")
    lab = meshops.components(f, len(v))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    comp_area = np.bincount(lab, weights=area)
    big = np.flatnonzero(comp_area >= SPECK_FRACTION * comp_area.sum())
    rep["dropped_specks"] = int(len(comp_area) - len(big))
    if len(big) > 1:
        if not keep_largest:
            shares = ", ".join(
                f"{100 * x / comp_area.sum():.0f} %" for x in sorted(comp_area[big], reverse=True)[:5]
            )
            raise ImportRefused(
                f"file: the mesh has {len(big)} separate pieces of comparable size (areas {shares}); "
                "a nasal airway is one piece where both sides meet in the nasopharynx. Join them "
                "in a mesh editor, or pass --keep-largest to import the largest piece only"
            )
        big = big[[int(np.argmax(comp_area[big]))]]
        rep["dropped_pieces"] = int(len(comp_area) - 1 - rep["dropped_specks"])
    f = f[np.isin(lab, big)]
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f], rep


def _edges_check(f: np.ndarray) -> None:
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, _, _, counts = meshops.unique_rows(e)
    n_bad = int((counts > 2).sum())
    if n_bad:
        raise ImportRefused(
            f"file: {n_bad:,} edges are shared by more than two triangles (non-manifold); repair "
            "the mesh (e.g. MeshLab: Cleaning and Repairing > Repair non Manifold Edges) and retry"
        )


def _close(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    _edges_check(f)
    mesh = trimesh.Trimesh(v, f, process=False)
    trimesh.repair.fix_winding(mesh)
    f = np.asarray(mesh.faces, dtype=np.int64)
    try:
        loops = meshops.boundary_loops(f)
    except ValueError as exc:
        raise ImportRefused(
            f"file: the open boundary cannot be closed ({exc}); close the openings in a mesh editor and retry"
        ) from None
    holes = []
    new_v, new_f = [v], [f]
    n = len(v)
    for loop in loops:
        c, tri = meshops.fill_loop(v, loop)
        tri = tri.copy()
        tri[:, 0] = n
        n += 1
        new_v.append(c)
        new_f.append(tri)
        holes.append({"outline": v[loop], "_faces": tri})
    v = np.concatenate(new_v)
    f = np.concatenate(new_f)
    vol = meshops.signed_volume(v, f)
    flipped = vol < 0
    if flipped:
        f = f[:, ::-1].copy()
    for h in holes:
        tri = h.pop("_faces")
        if flipped:
            tri = tri[:, ::-1]
        fn = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]).sum(axis=0)
        h["normal"] = fn / max(np.linalg.norm(fn), 1e-300)  # outward of the air volume
        h["area_m2"] = float(0.5 * np.linalg.norm(fn))
    # only real openings (>= 1 mm^2) are candidates for nostrils and outlets; smaller ones were cracks
    holes = [h for h in holes if h["area_m2"] >= 1e-6]
    if abs(vol) < 1e-7:
        raise ImportRefused(
            f"file: the surface encloses no volume ({abs(vol) * 1e6:.3g} cm^3 once its "
            f"{len(loops)} opening(s) are closed); an airway mesh must bound the air"
        )
    try:
        meshops.to_manifold(v, f)
    except ValueError as exc:
        raise ImportRefused(
            f"file: after filling {len(holes)} opening(s) the surface is still not a closed "
            f"2-manifold ({exc}); repair it in a mesh editor and retry"
        ) from None
    return v, f, holes


# ----------------------------------------------------------------------------------------------
# the pipeline


def _float32_surface(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v32 = v.astype(np.float32)
    uniq, _, inv, _ = meshops.unique_rows(v32)
    f = inv[f]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return meshops.canonical(uniq.astype(np.float64), f[ok])


STAGED_PREFIX = ".staged."
STAGED_MAX_AGE_S = 6 * 3600.0  # staged files of another host, or of the old name form, older than this


def _host() -> str:
    return socket.gethostname().replace(".", "_") or "host"


def _staged_prefix() -> str:
    return f"{STAGED_PREFIX}{_host()}.{os.getpid()}."


def clean_staged(root: Path | None = None, now: float | None = None) -> list[str]:
    """Remove the staged airways (``.staged.HOST.PID.*.stl``) that killed imports left in the anatomy
    folder: those of a process of this host that no longer runs, and any older than
    ``STAGED_MAX_AGE_S`` (another host's, or the older ``.staged.*.stl`` form). Returns their names.
    Every import calls it before staging its own file."""
    root = Path(root) if root is not None else anatomies_dir()
    now = time.time() if now is None else now
    host = _host()
    removed = []
    try:
        entries = list(root.glob(f"{STAGED_PREFIX}*.stl"))
    except OSError:
        return removed
    for p in entries:
        parts = p.name[len(STAGED_PREFIX) :].split(".")
        stale = False
        if len(parts) >= 3 and parts[0] == host and parts[1].isdigit():
            stale = not _process_alive(int(parts[1]))
        if not stale:
            try:
                stale = now - p.stat().st_mtime > STAGED_MAX_AGE_S
            except OSError:
                continue
        if stale:
            try:
                p.unlink()
                removed.append(p.name)
            except OSError:
                pass
    if removed:
        log.info("removed %d staged file(s) left by killed imports: %s", len(removed), removed)
    return removed


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _prepare_fields(meta: dict, stl: bytes, build_fields: bool) -> dict:
    """Derive the tissue (and the grid) from the staged airway; refuse if the tissue is not one solid."""
    info: dict = {}
    root = anatomies_dir()
    root.mkdir(parents=True, exist_ok=True)
    clean_staged(root)
    fd, tmp = tempfile.mkstemp(dir=root, prefix=_staged_prefix(), suffix=".stl")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(stl)
        t0 = time.perf_counter()
        try:
            tv, tf = tissue_of(meta, Path(tmp), hashlib.sha256(stl).hexdigest())
        except ValueError as exc:
            raise ImportRefused(f"file: the tissue around the airway could not be derived ({exc})") from None
        info["tissue_s"] = time.perf_counter() - t0
        info["tissue_faces"] = len(tf)
        if build_fields:
            t0 = time.perf_counter()
            grid_of(tv, tf, float(meta["grid"]["voxel_m"]), focus=read_stl(Path(tmp))[0])
            info["grid_s"] = time.perf_counter() - t0
    finally:
        os.unlink(tmp)
    return info


def import_surface(
    surf: SurfaceInput,
    name: str,
    units: str | None = None,
    scale: float = 1.0,
    landmarks=None,
    side: str = "right",
    keep_largest: bool = False,
    overwrite: bool = False,
    voxel: float = 0.5e-3,
    build_fields: bool = True,
) -> ImportResult:
    """Steps 3-7 on an already-read surface (the entry point for any reader)."""
    t_start = time.perf_counter()
    check_new_name(name, overwrite)
    if side not in ("right", "left"):
        raise ImportRefused("side: must be 'right' or 'left'")
    if not (0.1e-3 <= voxel <= 2e-3):
        raise ImportRefused("voxel: must be between 0.1 and 2 mm")
    units = units or surf.source.get("units")
    factor, units, guessed = units_factor(surf.vertices[np.unique(surf.faces)], units, scale)
    overrides = parse_overrides(landmarks, factor)
    v = surf.vertices * factor
    v, f, repair = _repair(v, surf.faces, keep_largest)
    v, f, holes = _close(v, f)
    repair["filled_openings"] = len(holes)
    try:
        est = lm.estimate(v, f, side=side, holes=holes, overrides=overrides)
    except lm.LandmarkError as exc:
        raise ImportRefused(str(exc)) from None
    rot, origin = est["rotation"], est["origin"]
    up, right = rot[2], rot[1]
    marks = {
        k: (complete_axes(val, up, right) if k in ("nostril", "other_nostril", "target") else val)
        for k, val in est["landmarks"].items()
    }
    marks = to_frame(marks, rot, origin)
    vc = (v - origin) @ rot.T
    vc, fc = _float32_surface(vc, f)
    stl = meshops.stl_bytes(vc, fc, header="swabsim imported airway")
    outlets = [
        {"ring": ((o["ring"] - origin) @ rot.T).tolist(), "outward": (rot @ o["outward"]).tolist()}
        for o in est["outlets"]
    ]
    src = dict(surf.source, units=units, units_guessed=guessed, scale=float(scale))
    meta = {
        "name": name,
        "units": "m",
        "kind": "imported",
        "provenance": f"imported from {src.get('file', 'a surface')} (sha256 {src.get('sha256', '?')[:12]}), "
        f"{units}{' (guessed)' if guessed else ''} x {scale:g}",
        "side": side,
        "medial_direction": [0.0, -1.0 if side == "right" else 1.0, 0.0],
        "frame": "clinical: origin nostril centre, +x posterior parallel to the palate, +z superior, "
        "+y patient right (y = z cross x)",
        **marks,
        "reached": {"rule": "tip within tolerance_m of the target patch", "tolerance_m": 0.002},
        "outlets": outlets,
        "tissue": {"options": TissueOptions().key()},
        "grid": {"voxel_m": float(voxel)},
        "source": src,
        "transform": {
            "note": "p_clinical = rotation @ (factor * p_file - origin)",
            "factor": factor,
            "rotation": rot.tolist(),
            "origin": origin.tolist(),
        },
        "repair": repair,
        "notes": est["notes"],
        "mesh_sha256": hashlib.sha256(stl).hexdigest(),
    }
    fields = _prepare_fields(meta, stl, build_fields)
    path = save_anatomy(name, stl, meta, overwrite=overwrite)
    report = {
        "repair": repair,
        "notes": est["notes"],
        "faces": len(fc),
        **fields,
        "total_s": time.perf_counter() - t_start,
    }
    log.info("imported %s: %s", name, report)
    return ImportResult(name, path, meta, report)


def import_mesh(
    path,
    name: str,
    units: str | None = None,
    scale: float = 1.0,
    landmarks=None,
    side: str = "right",
    keep_largest: bool = False,
    overwrite: bool = False,
    voxel: float = 0.5e-3,
    build_fields: bool = True,
    max_bytes: int | None = None,
    reader_options: dict | None = None,
) -> ImportResult:
    """Import an airway surface file (STL, OBJ, PLY, or any registered reader) as anatomy ``name``.

    ``units``: mm, cm or m (None: guessed from the size); ``scale``: extra factor after the units;
    ``landmarks``: overrides (a dict, JSON text or a JSON file path) in the file's coordinates and
    units. Raises :class:`ImportRefused` (a ValueError) and stores nothing on any problem."""
    check_new_name(name, overwrite)
    given = load_overrides(landmarks)
    options = {"side": side, **(reader_options or {})}
    if given:  # a label-volume reader then carries on without its own landmarks if they fail
        options["given_landmarks"] = sorted(given)
    surf = read_surface(path, max_bytes=max_bytes, reader_options=options)
    # a label-volume reader estimates the landmarks on the volume (swabsim.anatomy.volume_landmarks);
    # the ones the user gives (--landmarks) replace those of the same name
    from_volume = surf.source.pop("landmarks", None)
    if from_volume:
        landmarks = {**from_volume, **(given or {})}
    return import_surface(
        surf,
        name,
        units=units,
        scale=scale,
        landmarks=landmarks,
        side=side,
        keep_largest=keep_largest,
        overwrite=overwrite,
        voxel=voxel,
        build_fields=build_fields,
    )


def build_phantom(params, name: str, overwrite: bool = False, build_fields: bool = True) -> ImportResult:
    """Generate a phantom variant from ``params`` (a dict, JSON text or JSON file path) and store it."""
    t0 = time.perf_counter()
    check_new_name(name, overwrite)
    if isinstance(params, (str, Path)):
        text = str(params)
        if not text.lstrip().startswith("{") and Path(text).is_file():
            text = Path(text).read_text()
        try:
            params = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ImportRefused(f"params: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(params, dict):
        raise ImportRefused("params: must be a JSON object of phantom parameters")
    p = PhantomParams(**params)  # pydantic ValidationError names the field
    ph = generate_phantom(p, name=name)
    changed = {
        k: val
        for k, val in p.model_dump(mode="json").items()
        if val != PhantomParams().model_dump(mode="json")[k]
    }
    meta = dict(
        ph.metadata,
        kind="built",
        provenance=f"{ph.metadata['provenance']}, variant {json.dumps(changed, sort_keys=True)}",
    )
    fields = _prepare_fields(meta, ph.stl, build_fields)
    path = save_anatomy(name, ph.stl, meta, overwrite=overwrite)
    return ImportResult(name, path, meta, {"changed": changed, **fields, "total_s": time.perf_counter() - t0})
