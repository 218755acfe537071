"""Anatomy benchmark rows: building the phantom's collision grid, and the instant clearance query.

- ``sdf_build_s`` (goal 60 s): from the shipped airway, derive the tissue and build the signed-
  distance grid at the shipped voxel (0.5 mm), bypassing every cache. ``--quick``: a 1 mm voxel.
- ``clearance_query_ms`` (goal 10 ms): the median time of the rigid-line clearance
  (:func:`swabsim.anatomy.clearance`) over random lines from the nostril ellipse to the
  target ellipse of the phantom (seed 0), fields loaded beforehand. 200 lines; ``--quick``: 20.
- ``real_import_s`` (goal 60 s): ``swabsim anatomy import`` of the real CBCT airway
  (``../shared/anatomy/cbct_upper_airway_label.nii.gz`` beside the repository), wall clock of the
  command in a fresh process with empty data and cache folders (read, leaks, landmarks, surface,
  pipeline, tissue and grid). ``--quick``: ``--no-fields`` (no grid). NaN, with the reason, when the
  case is absent.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..anatomy import clearance, get_anatomy
from ..anatomy.sdf import GridSpec, build_sdf
from ..anatomy.store import read_stl, shipped_dir
from ..anatomy.tissue import TissueOptions, derive_tissue
from . import row

__all__ = ["clearance_query_ms", "real_import_s", "sdf_build_s"]


@row("sdf_build_s", unit="s", goal=60.0)
def sdf_build_s(quick: bool) -> dict:
    folder = shipped_dir()
    meta = json.loads((folder / "phantom.json").read_text())
    voxel = 1e-3 if quick else float(meta["grid"]["voxel_m"])
    t0 = time.perf_counter()
    v, f = read_stl(folder / "phantom.stl")
    tv, tf, _ = derive_tissue(
        v,
        f,
        [meta["nostril"], meta["other_nostril"]],
        meta.get("outlets", []),
        TissueOptions(**meta["tissue"]["options"]),
    )
    t1 = time.perf_counter()
    arrays = build_sdf(tv, tf, GridSpec(voxel=voxel), focus=v)
    t2 = time.perf_counter()
    return {
        "value": t2 - t0,
        "tissue_s": round(t1 - t0, 3),
        "grid_s": round(t2 - t1, 3),
        "voxel_m": voxel,
        "grid_shape": list(arrays["values"].shape),
        "tissue_faces": len(tf),
    }


@row("clearance_query_ms", unit="ms", goal=10.0)
def clearance_query_ms(quick: bool) -> dict:
    a = get_anatomy("phantom")
    a.field("grid")
    a.field("exact")
    n = 20 if quick else 200
    rng = np.random.default_rng(0)
    starts = a.nostril.sample(rng, n)
    ends = a.target_ellipse.sample(rng, n)
    clearance(a, starts[0], ends[0])  # warm
    times, feasible = [], 0
    for s, e in zip(starts, ends):
        t0 = time.perf_counter()
        out = clearance(a, s, e)
        times.append((time.perf_counter() - t0) * 1e3)
        feasible += out["feasible"]
    times.sort()
    return {
        "value": statistics.median(times),
        "p95_ms": times[int(0.95 * (len(times) - 1))],
        "max_ms": times[-1],
        "lines": n,
        "feasible_lines": feasible,
    }


@row("real_import_s", unit="s", goal=60.0)
def real_import_s(quick: bool) -> dict:
    case = Path(__file__).resolve().parents[4] / "shared" / "anatomy" / "cbct_upper_airway_label.nii.gz"
    if not case.is_file():
        return {"value": float("nan"), "skipped": f"the real CBCT case is absent ({case})"}
    with tempfile.TemporaryDirectory(prefix="swabsim-bench-real-") as tmp:
        env = dict(
            os.environ, SWABSIM_DATA_DIR=str(Path(tmp) / "data"), SWABSIM_CACHE_DIR=str(Path(tmp) / "cache")
        )
        cmd = [
            sys.executable,
            "-m",
            "swabsim",
            "anatomy",
            "import",
            str(case),
            "--name",
            "real_bench",
            "--json",
        ]
        if quick:
            cmd.append("--no-fields")
        t0 = time.perf_counter()
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t0
    rep = json.loads(out.stdout)
    vol = rep["metadata"]["source"]["volume"]
    return {
        "value": wall,
        "read_s": vol["read_s"],
        "tissue_s": round(rep["report"].get("tissue_s", float("nan")), 2),
        "grid_s": round(rep["report"].get("grid_s", float("nan")), 2),
        "pipeline_total_s": round(rep["report"]["total_s"], 2),
        "faces": rep["report"]["faces"],
        "with_grid": not quick,
    }
