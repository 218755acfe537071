"""Mesh-backed anatomies: the shipped phantom (``meshes/``) and those built or imported into the data
folder (``get_settings().data_dir / "anatomies" / NAME/``, i.e. ``$SWABSIM_DATA_DIR/anatomies``).

A stored anatomy is a folder holding ``airway.stl`` (the airway surface, clinical frame, metres) and
``anatomy.json`` (the metadata of ``swabsim anatomy show``). Everything else is derived and cached by
content hash (:func:`swabsim.cache.cached_arrays`): the tissue solid (namespace ``tissue``) and the
signed-distance grid (namespace ``sdf``). Folders are written atomically (a temporary folder renamed
into place), so a failed build or import stores nothing.

trimesh (reading an STL) and scipy.optimize (regenerating a phantom) are imported where they are used,
so that ``import swabsim.anatomy`` stays light for the analytic anatomies.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..cache import cache_key, cached_arrays
from ..settings import get_settings
from . import meshops, mucosa
from .analytic import analytic_anatomies
from .base import Anatomy
from .exact import ExactField
from .sdf import GridField, GridSpec, build_sdf
from .tissue import TissueOptions, derive_tissue

__all__ = [
    "NAME_PATTERN",
    "anatomies_dir",
    "anatomy_from_files",
    "check_new_name",
    "generation",
    "grid_of",
    "mesh_anatomies",
    "read_stl",
    "remove_anatomy",
    "save_anatomy",
    "shipped_dir",
    "stored_names",
    "tissue_of",
]

log = logging.getLogger(__name__)

NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$"
_SHIPPED = ("phantom", "phantom_narrow")  # meshes/<name>.stl + <name>.json (phantom.SHIPPED_VARIANTS)
TISSUE_VERSION = 1
_generation = 0  # bumped whenever this process stores or removes an anatomy


def generation() -> int:
    """How many times this process has stored or removed an anatomy: the registry drops the anatomies
    it has loaded when this changes."""
    return _generation


def _changed() -> None:
    global _generation
    _generation += 1


def anatomies_dir() -> Path:
    return get_settings().data_dir / "anatomies"


def shipped_dir() -> Path:
    """``meshes/`` at the top of the source tree."""
    return Path(__file__).resolve().parents[3] / "meshes"


def read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A binary or ASCII STL as (vertices (V, 3) float64, faces (F, 3) int64), vertices merged exactly."""
    import trimesh  # on use: loading swabsim.anatomy stays light (see the package docstring)

    mesh = trimesh.load(str(path), file_type="stl", force="mesh", process=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    uniq, _, inv, _ = meshops.unique_rows(v)
    return uniq, inv[f]


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def tissue_of(meta: dict, airway_path: Path, mesh_sha: str) -> tuple[np.ndarray, np.ndarray]:
    """The tissue surface derived from the airway (cached by the airway's hash and the options)."""
    opts = TissueOptions(**meta.get("tissue", {}).get("options", {}))
    nostrils = [meta["nostril"]] + ([meta["other_nostril"]] if meta.get("other_nostril") else [])
    outlets = meta.get("outlets", [])
    key = cache_key(
        {
            "airway": mesh_sha,
            "nostrils": nostrils,
            "outlets": outlets,
            "options": opts.key(),
            "version": TISSUE_VERSION,
        }
    )

    def compute():
        v, f = read_stl(airway_path)
        tv, tf, _ = derive_tissue(v, f, nostrils, outlets, opts)
        return {"vertices": tv, "faces": tf}

    arrays = cached_arrays("tissue", key, compute)
    return arrays["vertices"], arrays["faces"]


def grid_of(tissue_v: np.ndarray, tissue_f: np.ndarray, voxel: float, focus: np.ndarray | None = None):
    """The grid field of a tissue surface (cached by the mesh hash, the build spec and the focus)."""
    spec = GridSpec(voxel=voxel)
    payload = {"tissue": meshops.mesh_sha256(tissue_v, tissue_f), "spec": dict(spec)}
    if focus is not None:
        payload["focus"] = hashlib.sha256(np.ascontiguousarray(focus, dtype="<f8").tobytes()).hexdigest()
    key = cache_key(payload)
    arrays = cached_arrays("sdf", key, lambda: build_sdf(tissue_v, tissue_f, spec, focus=focus))
    return GridField(arrays["values"], arrays["origin"], float(arrays["spacing"][0]), arrays["normals"])


def anatomy_from_files(meta: dict, airway_path: Path) -> Anatomy:
    """An :class:`Anatomy` with lazy ``grid`` and ``exact`` fields for a stored airway + metadata."""
    airway_path = Path(airway_path)
    sha = meta.get("mesh_sha256") or _sha256_file(airway_path)
    state: dict = {}

    def tissue():
        if "tissue" not in state:
            state["tissue"] = tissue_of(meta, airway_path, sha)
        return state["tissue"]

    def grid():
        voxel = float(meta.get("grid", {}).get("voxel_m", 0.5e-3))
        focus = read_stl(airway_path)[0]
        g = grid_of(*tissue(), voxel, focus=focus)
        try:
            mucosa.attach(g, meta, focus=focus)  # the mucosa map (table columns 4, 5), cached like the grid
        except ValueError:
            raise  # bad overrides in metadata['mucosa']: the message names the key
        except Exception as exc:
            log.warning("anatomy %s: no mucosa map (%s); the mucosa law's defaults apply", meta["name"], exc)
            g.mucosa_summary = {"error": f"no mucosa map: {exc}; the mucosa law's defaults apply"}
        return g

    def exact():
        screen = anatomy.field("grid")
        f = ExactField(*tissue(), screen=screen)
        f.query_tissue = screen.query_tissue  # the mucosa map is the grid's (swabsim.anatomy.mucosa)
        f.mucosa_summary = screen.mucosa_summary
        return f

    anatomy = Anatomy(
        meta["name"], meta, {"grid": grid, "exact": exact}, default_field="grid", mesh_path=str(airway_path)
    )
    return anatomy


def _phantom(name: str = "phantom") -> Anatomy:
    folder = shipped_dir()
    stl, js = folder / f"{name}.stl", folder / f"{name}.json"
    if stl.exists() and js.exists():
        meta = json.loads(js.read_text())
        return anatomy_from_files(meta, stl)
    # an installed package without the source tree: regenerate (deterministic) into the cache
    from .phantom import generate_shipped  # scipy.optimize: only on this path

    ph = generate_shipped(name)
    path = get_settings().resolved_cache_dir / "phantom" / f"{ph.metadata['mesh_sha256'][:32]}.stl"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(ph.stl)
        os.replace(tmp, path)
    return anatomy_from_files(ph.metadata, path)


def stored_names() -> list[str]:
    root = anatomies_dir()
    if not root.is_dir():
        return []
    return sorted(
        p.name
        for p in root.iterdir()
        if p.is_dir()
        and re.match(NAME_PATTERN, p.name)
        and (p / "anatomy.json").is_file()
        and (p / "airway.stl").is_file()
    )


def _stored(name: str):
    def load() -> Anatomy:
        folder = anatomies_dir() / name
        meta = json.loads((folder / "anatomy.json").read_text())
        meta["name"] = name
        return anatomy_from_files(meta, folder / "airway.stl")

    return load


def mesh_anatomies() -> dict:
    """name -> zero-argument constructor: the shipped phantoms, then the stored ones."""
    out = {name: functools.partial(_phantom, name) for name in _SHIPPED}
    for name in stored_names():
        if name not in out:
            out[name] = _stored(name)
    return out


def check_new_name(name: str, overwrite: bool = False) -> None:
    """Refuse a name that is malformed, shipped or analytic, or taken (unless ``overwrite``)."""
    if not isinstance(name, str) or not re.match(NAME_PATTERN, name):
        raise ValueError(
            f"name: {name!r} must start with a letter and use only letters, digits, '_', '.', '-' "
            "(at most 64 characters)"
        )
    if name in _SHIPPED or name in analytic_anatomies():
        raise ValueError(f"name: {name!r} is a built-in anatomy; choose another name")
    if not overwrite and (anatomies_dir() / name).exists():
        raise ValueError(f"name: an anatomy called {name!r} already exists (pass --overwrite to replace it)")


def save_anatomy(name: str, stl_bytes: bytes, metadata: dict, overwrite: bool = False) -> Path:
    """Store an anatomy folder atomically; returns its path. ``metadata['mesh_sha256']`` is set here."""
    check_new_name(name, overwrite)
    root = anatomies_dir()
    root.mkdir(parents=True, exist_ok=True)
    meta = dict(metadata, name=name, mesh_sha256=hashlib.sha256(stl_bytes).hexdigest())
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{name}."))
    try:
        (tmp / "airway.stl").write_bytes(stl_bytes)
        (tmp / "anatomy.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        dest = root / name
        if dest.exists():
            old = Path(tempfile.mkdtemp(dir=root, prefix=f".{name}.old."))
            os.replace(dest, old / name)
            os.replace(tmp, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _changed()
    return root / name


def remove_anatomy(name: str) -> None:
    folder = anatomies_dir() / name
    if name in _SHIPPED or not re.match(NAME_PATTERN, name) or not folder.is_dir():
        raise ValueError(f"name: no stored anatomy called {name!r}")
    shutil.rmtree(folder)
    _changed()
