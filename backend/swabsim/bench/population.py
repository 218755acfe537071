"""Population benchmark rows (NasalSeg, Zhang Y. et al. 2024, CC BY 4.0; ``../shared/anatomy/nasalseg``).

- ``population_import_s_per_case`` (goal 20 s): ``swabsim population import`` of the first cases of
  the shared folder (sorted by name; 10, ``--quick``: 2) with labels 3,4,5, in-process (one case at a
  time, so each case's seconds are its own), with the collision grid, into empty data and cache
  folders: the median wall seconds per imported case (and the median CPU seconds, the cost without
  the machine's load).
- ``robust_optimize_s`` (goal 600 s): ``swabsim robust --method rounds`` over 30 imported cases
  (``--quick``: 3) at 0.6 N with the mucosa preset (the population study's settings), 48 paths in 3
  rounds (``--quick``: 8 in 2), on a LocalCluster of 2 workers; the cases are imported (with grids)
  first, outside the timing. Extra keys: insertions, seconds per insertion (wall, both workers), the
  optimum in clinical terms and its success rate on the cases.
Both rows report their progress (the CLI's tqdm bar): per imported case, then per evaluation.
NaN, with the reason, when the shared data are absent.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from ..anatomy import registry
from ..cli.studies import _client
from ..studies.population import import_population
from ..studies.robust import RobustParams, robust
from . import row

__all__ = ["population_import_s_per_case", "robust_optimize_s"]

NASALSEG = Path(__file__).resolve().parents[4] / "shared" / "anatomy" / "nasalseg"


def _env(tmp: str) -> dict:
    old = {k: os.environ.get(k) for k in ("SWABSIM_DATA_DIR", "SWABSIM_CACHE_DIR")}
    os.environ["SWABSIM_DATA_DIR"] = str(Path(tmp) / "data")
    os.environ["SWABSIM_CACHE_DIR"] = str(Path(tmp) / "cache")
    registry.clear_cache()
    return old


def _restore(old: dict) -> None:
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    registry.clear_cache()


@row("population_import_s_per_case", unit="s", goal=20.0)
def population_import_s_per_case(quick: bool, progress=None) -> dict:
    if not NASALSEG.is_dir():
        return {"value": float("nan"), "skipped": f"the NasalSeg cases are absent ({NASALSEG})"}
    n = 2 if quick else 10
    with tempfile.TemporaryDirectory(prefix="swabsim-bench-pop-") as tmp:
        old = _env(tmp)
        try:
            res = import_population(NASALSEG, label="3,4,5", prefix="bench", limit=n, progress=progress)
        finally:
            _restore(old)
    return {
        "value": res["median_seconds"] if res["median_seconds"] is not None else float("nan"),
        "median_cpu_s": res["median_cpu_s"],
        "cases": n,
        "imported": len(res["imported"]),
        "refused": [r["file"] for r in res["refused"]],
        "with_grid": True,
        "credit": res["credit"],
    }


@row("robust_optimize_s", unit="s", goal=600.0)
def robust_optimize_s(quick: bool, progress=None) -> dict:
    if not NASALSEG.is_dir():
        return {"value": float("nan"), "skipped": f"the NasalSeg cases are absent ({NASALSEG})"}
    n, evals, rounds = (3, 8, 2) if quick else (30, 48, 3)
    force = 0.6
    share = 0.2  # of the bar for the import
    bar = progress or (lambda f: None)
    with tempfile.TemporaryDirectory(prefix="swabsim-bench-robust-") as tmp:
        old = _env(tmp)
        try:
            with _client(2) as client:
                imp = import_population(
                    NASALSEG,
                    label="3,4,5",
                    prefix="rb",
                    limit=n + 3,
                    client=client,
                    progress=lambda f: bar(share * f),
                )
                names = [r["name"] for r in imp["imported"]][:n]
                p = RobustParams(
                    anatomies=",".join(names),
                    force=force,
                    tissue="mucosa",
                    method="rounds",
                    rounds=rounds,
                    max_evaluations=evals,
                )
                t0 = time.perf_counter()
                res = robust(p, client=client, progress=lambda f, _m="": bar(share + (1 - share) * f))
                wall = time.perf_counter() - t0
        finally:
            _restore(old)
    insertions = res["evaluations"] * len(names)
    return {
        "value": wall,
        "anatomies": len(names),
        "evaluations": res["evaluations"],
        "insertions": insertions,
        "s_per_insertion": round(wall / max(insertions, 1), 3),
        "success_rate": res["success_rate"],
        "pitch_deg": res["pitch_deg"],
        "yaw_deg": res["yaw_deg"],
        "offset_fraction": res["offset_fraction"],
        "force_N": force,
        "tissue": "mucosa",
        "method": "rounds",
        "rounds": rounds,
        "credit": imp["credit"],
    }
