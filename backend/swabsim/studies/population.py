"""A population of real noses: batch import of a folder of label volumes, and the population report.

:func:`import_population` imports every label volume (.nii, .nii.gz, .nrrd) of a folder as anatomy
``PREFIX_STEM`` (``P002_seg.nrrd`` with prefix ``ns`` -> ``ns_P002``), one task per case on the
worker pool (:func:`swabsim.studies.parallel.map_tasks`: in-process or on a Dask client). Before
anything is imported every file is read and checked (a readable 3-D label volume holding every
requested label): a folder with no volume, or a file without a requested label, is bad input and
nothing is imported. A case whose landmarks cannot be placed is refused with its one-line reason and
stores nothing (each case is imported atomically by :func:`swabsim.anatomy.importer.import_mesh`).

:func:`case_figures` gives the landmark figures of one imported anatomy (the report's row);
:func:`population_report` tabulates them over the anatomies of a prefix and draws the distributions
beside the published ranges (Callesen et al. 2021: swab length to the posterior nasopharyngeal wall
9.40 +- 0.64 cm in 109 adults).

:func:`mark_duplicates` / :func:`distinct_anatomies`: cases whose airway surface repeats an earlier
one's byte for byte (15 of NasalSeg's 96 importable cases) are marked on import and counted once by
the studies over a population.

Results from ``../shared/anatomy/nasalseg`` must be credited: :data:`CREDIT`.

One file of about 600 lines: the population workflow (check, import, duplicates, report, floor
lines and their job kinds) reads one folder's cases and their landmark figures; each part is short.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import logging
import re
import time
from pathlib import Path

import numpy as np
from pydantic import Field, field_validator

from .kinds import kind
from .parallel import map_tasks, setup
from .params import LIMITS, EngineOptions, SimOptions, _Model
from .runner import JobOutput
from .simulate_job import run_record
from .sweep import wilson_interval

__all__ = [
    "CALLESEN_MM",
    "CREDIT",
    "FloorLineParams",
    "PopulationError",
    "PopulationImportParams",
    "api_check",
    "case_figures",
    "case_name",
    "floor_line_outcomes",
    "import_population",
    "list_volumes",
    "population_report",
    "report_csv",
    "report_figure",
    "resolve_anatomies",
]

log = logging.getLogger(__name__)

CREDIT = "NasalSeg, Zhang Y. et al. 2024, CC BY 4.0"
CALLESEN_MM = (94.0, 6.4)  # swab length to the posterior nasopharyngeal wall, mean and SD (109 adults)
PLAUSIBLE_MM = (60.0, 115.0)  # nostril-to-target lengths accepted as an adult nose
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".nrrd")
REPORT_KEYS = (
    "name",
    "file",
    "nostril_to_target_mm",
    "tip_to_target_mm",
    "floor_line_mm",
    "palate_angle_deg",
    "septum_angle_deg",
    "nostril_width_mm",
    "nostril_height_mm",
    "nostril_area_mm2",
    "narrowest_floor_mm",
    "narrowest_floor_at_mm",
    "choanae_behind_tip_mm",
    "side",
)


class PopulationError(ValueError):
    """Bad input for a population import (the message is one line naming the field)."""


class PopulationImportParams(_Model):
    """Batch import of a folder of label volumes, one anatomy per volume (in parallel on the workers)."""

    folder: str = Field(
        ..., min_length=1, max_length=1000, description="Folder of label volumes (server side)."
    )
    label: str = Field(
        "3,4,5",
        pattern=r"^(all|[0-9]+(,[0-9]+)*)$",
        max_length=100,
        description="Label N, a list 3,4,5, or all.",
    )
    prefix: str = Field("ns", pattern=r"^[A-Za-z][A-Za-z0-9_.-]{0,30}$", description="Anatomy name prefix.")
    side: str = Field("right", pattern=r"^(right|left)$", description="Modelled nostril.")
    overwrite: bool = Field(False, description="Replace stored anatomies of the same names.")
    build_fields: bool = Field(True, description="Build the collision grids now (else on first use).")
    limit: int | None = Field(None, ge=1, le=10_000, description="Import only the first N volumes (by name).")


def list_volumes(folder) -> list[Path]:
    folder = Path(folder)
    try:
        is_dir = folder.is_dir()
    except OSError as e:  # e.g. a name too long for the file system (found by the live fuzz: a 500)
        raise PopulationError(f"folder: cannot be read ({e.strerror or e})") from None
    if not is_dir:
        raise PopulationError(f"folder: {folder} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.name.lower().endswith(VOLUME_SUFFIXES))
    if not files:
        n = sum(1 for p in folder.iterdir() if p.is_file())
        raise PopulationError(
            f"folder: {folder} holds no label volume (.nii, .nii.gz, .nrrd)"
            + (f"; its {n} file(s) are of other kinds" if n else "; it is empty")
        )
    return files


def case_name(prefix: str, path: Path) -> str:
    stem = path.name
    for suf in VOLUME_SUFFIXES:
        if stem.lower().endswith(suf):
            stem = stem[: -len(suf)]
            break
    stem = re.sub(r"_seg$", "", stem)
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", stem)
    return f"{prefix}_{stem}"[:64]


def precheck(files, label) -> None:
    """Every file a readable label volume holding every requested label, else one line (nothing imported)."""
    from ..anatomy.importer import ImportRefused
    from ..anatomy.volume import load_volume, parse_label

    try:
        lab = parse_label(label)
    except ImportRefused as exc:
        raise PopulationError(str(exc)) from None
    for f in files:
        try:
            vol = load_volume(f)
        except ImportRefused as exc:
            raise PopulationError(f"{exc} (nothing imported)") from None
        if lab == "all":
            continue
        present = set(np.unique(vol.data).tolist())
        missing = [x for x in lab if x not in present]
        if missing:
            raise PopulationError(
                f"label: {f.name} has no voxel of label {','.join(map(str, missing))} (labels present: "
                f"{sorted(int(x) for x in present if x != 0)[:20]}); nothing imported"
            )


def mark_duplicates(rows: list[dict]) -> list[dict]:
    """Rows (imported cases, in order) whose airway surface is byte for byte an earlier row's
    (``mesh_sha256``: NasalSeg's P002 and P003 are, from two different files) get ``duplicate_of``;
    returns [{"name", "duplicate_of"}]."""
    first: dict[str, str] = {}
    out = []
    for r in rows:
        h = r.get("mesh_sha256")
        if not h:
            continue
        if h in first:
            r["duplicate_of"] = first[h]
            out.append({"name": r["name"], "duplicate_of": first[h]})
        else:
            first[h] = r["name"]
    return out


def distinct_anatomies(names: list[str]) -> tuple[list[str], list[dict]]:
    """(names without the anatomies whose airway surface repeats an earlier one's, the dropped ones
    as {"name", "duplicate_of"}): a study over a population counts each nose once."""
    from ..anatomy import get_anatomy

    rows = [{"name": n, "mesh_sha256": get_anatomy(n).metadata.get("mesh_sha256")} for n in names]
    dropped = mark_duplicates(rows)
    return [r["name"] for r in rows if "duplicate_of" not in r], dropped


def resolve_anatomies(spec) -> list[str]:
    """Stored anatomy names from "A,B,C" (or a list); ``PREFIX_*`` (any fnmatch pattern) picks every
    stored match; unknown names and empty patterns are bad input naming ``anatomies``."""
    from ..anatomy import list_anatomies

    items = spec if isinstance(spec, (list, tuple)) else str(spec).split(",")  # "A,B,C" or a list
    items = [str(x).strip() for x in items if str(x).strip()]
    known = list_anatomies()
    out: list[str] = []
    for it in items:
        if "*" in it:
            hit = sorted(n for n in known if fnmatch.fnmatchcase(n, it))
            if not hit:
                raise PopulationError(f"anatomies: no stored anatomy matches {it!r}")
            out.extend(h for h in hit if h not in out)
        elif it not in known:
            raise PopulationError(
                f"anatomies: unknown anatomy {it!r} (swabsim anatomy list shows the known ones)"
            )
        elif it not in out:
            out.append(it)
    if not out:
        raise PopulationError("anatomies: give at least one anatomy name")
    return out


def case_figures(meta: dict) -> dict:
    """The report row of one imported anatomy (lengths mm, angles deg) from its metadata."""
    from ..anatomy.landmarks import floor_line

    nos, tgt = meta["nostril"], meta["target"]
    c0, c1 = np.asarray(nos["center"], float), np.asarray(tgt["center"], float)
    s, e = floor_line(meta)
    rot = np.asarray(meta["transform"]["rotation"], float)  # rows: clinical x, y, z in file coordinates
    vol = (meta.get("source") or {}).get("volume") or {}
    lmr = vol.get("landmarks") or {}
    x_file, y_file = rot[0], rot[1]
    # LPS: +y posterior, +z superior; palate angle: the floor line's rise toward the back
    palate = float(np.degrees(np.arcsin(np.clip(x_file[2], -1, 1))))
    # septum: its normal's angle from the scan's left-right axis
    septum = float(np.degrees(np.arccos(np.clip(abs(y_file[0]), 0, 1))))
    semi = [float(x) * 1e3 for x in nos["semi_axes"]]
    fp = lmr.get("floor_passage") or {}
    ell = (lmr.get("nostril_ellipses") or {}).get(meta.get("side", "right")) or {}
    tip_to_target = lmr.get("target_behind_tip_mm")
    return {
        "name": meta.get("name"),
        "file": (meta.get("source") or {}).get("file"),
        "side": meta.get("side", "right"),
        "nostril_to_target_mm": round(float(np.linalg.norm(c1 - c0)) * 1e3, 2),
        "tip_to_target_mm": tip_to_target,
        "floor_line_mm": round(float(np.linalg.norm(np.subtract(e, s))) * 1e3, 2),
        "palate_angle_deg": round(palate, 2),
        "septum_angle_deg": round(septum, 2),
        "nostril_width_mm": round(2 * semi[1], 2),
        "nostril_height_mm": round(2 * semi[0], 2),
        "nostril_area_mm2": round(float(np.pi * semi[0] * semi[1]), 1),
        "nostril_behind_tip_mm": ell.get("behind_tip_mm"),
        "narrowest_floor_mm": fp.get("narrowest_width_mm"),
        "narrowest_floor_at_mm": fp.get("at_behind_tip_mm"),
        "choanae_behind_tip_mm": lmr.get("choanae_behind_tip_mm"),
        "header": vol.get("header"),
    }


def _import_case(
    path, name, label, side, overwrite, build_fields, *, should_stop=None, emit=None, progress=None
):
    """One case (a map_tasks task, module-level for Dask): {"imported": row} or {"refused": ...}.

    A case whose ``side`` cavity does not reach the nasopharynx while the other one does
    (:class:`swabsim.anatomy.volume.SideRefused`) is imported from the other side, with a note."""
    from ..anatomy.importer import ImportRefused, import_mesh
    from ..anatomy.volume import SideRefused

    t0, c0 = time.perf_counter(), time.process_time()
    note = None

    def one(which):
        return import_mesh(
            path,
            name=name,
            side=which,
            overwrite=overwrite,
            build_fields=build_fields,
            reader_options={"label": label},
        )

    try:
        try:
            res = one(side)
        except SideRefused as exc:
            note = f"{str(exc).splitlines()[0]} -> imported the {exc.other} side"
            side = exc.other
            res = one(side)
    except ImportRefused as exc:
        return {"refused": {"file": Path(path).name, "name": name, "reason": str(exc).splitlines()[0]}}
    except Exception as exc:  # one broken case must not stop the population
        log.exception("population import of %s failed", path)
        return {"refused": {"file": Path(path).name, "name": name, "reason": f"{type(exc).__name__}: {exc}"}}
    row = case_figures(res.metadata)
    row["mesh_sha256"] = res.metadata.get("mesh_sha256")
    if note:
        row["note"] = note
    row["seconds"] = round(time.perf_counter() - t0, 2)
    row["cpu_s"] = round(time.process_time() - c0, 2)  # this process's CPU time: the cost without the load
    row["stage_s"] = {
        k: round(float(res.report[k]), 2) for k in ("tissue_s", "grid_s", "total_s") if k in res.report
    }
    lo, hi = PLAUSIBLE_MM
    row["plausible"] = bool(lo <= row["nostril_to_target_mm"] <= hi)
    return {"imported": row}


def import_population(
    folder,
    label="3,4,5",
    prefix: str = "ns",
    side: str = "right",
    overwrite: bool = False,
    build_fields: bool = True,
    limit: int | None = None,
    client=None,
    progress=None,
    cancelled=None,
) -> dict:
    """Import every label volume of ``folder``; returns {"imported": [...], "refused": [...], ...}."""
    from ..anatomy.store import NAME_PATTERN

    if not re.match(NAME_PATTERN, f"{prefix}_x"):
        raise PopulationError(f"prefix: {prefix!r} must start with a letter (letters, digits, _ . -)")
    files = list_volumes(folder)
    if limit is not None:
        files = files[:limit]
    precheck(files, label)
    names = [case_name(prefix, f) for f in files]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise PopulationError(f"folder: two files give the anatomy name {min(dup)!r}; rename one")
    t0 = time.perf_counter()
    items = [(str(f), n, label, side, overwrite, build_fields) for f, n in zip(files, names)]
    out = map_tasks(_import_case, items, client=client, progress=progress, cancelled=cancelled)
    imported = [o["imported"] for o in out if "imported" in o]
    refused = [o["refused"] for o in out if "refused" in o]
    duplicates = mark_duplicates(imported)
    secs = [r["seconds"] for r in imported]
    lo, hi = PLAUSIBLE_MM
    return {
        "imported": imported,
        "refused": refused,
        "duplicates": duplicates,
        "files": len(files),
        "plausible": sum(1 for r in imported if r["plausible"]),
        "plausible_range_mm": list(PLAUSIBLE_MM),
        "median_seconds": round(float(np.median(secs)), 2) if secs else None,
        "median_cpu_s": round(float(np.median([r["cpu_s"] for r in imported])), 2) if imported else None,
        "wall_s": round(time.perf_counter() - t0, 2),
        "label": label,
        "prefix": prefix,
        "credit": CREDIT,
        "note": f"nostril_to_target_mm: nostril ellipse centre to target centre; plausible if {lo:g}-{hi:g} mm",
    }


# ----------------------------------------------------------------------------------------------
# the report


def population_report(prefix: str = "ns", names=None) -> dict:
    """Rows of :func:`case_figures` over the stored anatomies named ``PREFIX_*`` (or ``names``)."""
    from ..anatomy import get_anatomy, list_anatomies

    if names is None:
        names = [n for n in list_anatomies() if n.startswith(f"{prefix}_")]
    if not names:
        raise PopulationError(f"prefix: no stored anatomy is named {prefix}_*; run swabsim population import")
    rows = [case_figures(dict(get_anatomy(n).metadata, name=n)) for n in sorted(names)]
    summary = {}
    for key in REPORT_KEYS[2:]:
        vals = np.array([r[key] for r in rows if isinstance(r.get(key), (int, float))], float)
        if len(vals):
            summary[key] = {
                "n": len(vals),
                "median": round(float(np.median(vals)), 2),
                "p5": round(float(np.quantile(vals, 0.05)), 2),
                "p95": round(float(np.quantile(vals, 0.95)), 2),
                "mean": round(float(vals.mean()), 2),
                "sd": round(float(vals.std(ddof=1)), 2) if len(vals) > 1 else 0.0,
            }
    return {
        "cases": rows,
        "summary": summary,
        "published": {
            "swab_length_to_posterior_nasopharyngeal_wall_mm": {
                "mean": CALLESEN_MM[0],
                "sd": CALLESEN_MM[1],
                "n": 109,
                "source": "Callesen et al., Diagnostics 2021",
            }
        },
        "credit": CREDIT,
    }


def report_csv(report: dict) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(REPORT_KEYS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in report["cases"]:
        w.writerow(r)
    buf.write(f"# {CREDIT}\n")
    return buf.getvalue()


def report_figure(report: dict) -> bytes:
    """Distribution plots (PNG): lengths beside Callesen et al. 2021, angles, nostril size, floor width."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["cases"]

    def col(k):
        return np.array([r[k] for r in rows if isinstance(r.get(k), (int, float))], float)

    fig, axs = plt.subplots(2, 3, figsize=(13, 7.5))
    ax = axs[0, 0]
    m, sd = CALLESEN_MM
    bins = np.arange(50, 125, 2.5)
    ax.hist(col("tip_to_target_mm"), bins=bins, alpha=0.6, label="nose tip to target (depth)")
    ax.hist(col("nostril_to_target_mm"), bins=bins, alpha=0.6, label="nostril ellipse to target")
    ax.axvspan(m - sd, m + sd, color="k", alpha=0.15, label="Callesen 2021: 94.0 +- 6.4 mm")
    ax.axvline(m, color="k", lw=1)
    ax.set_xlabel("mm")
    ax.set_title("length to the posterior nasopharyngeal wall")
    ax.legend(fontsize=7)
    for ax, key, title in (
        (axs[0, 1], "palate_angle_deg", "palate: rise toward the back (deg)"),
        (axs[0, 2], "septum_angle_deg", "septum normal from left-right (deg)"),
        (axs[1, 0], "nostril_area_mm2", "nostril ellipse area (mm^2)"),
        (axs[1, 1], "narrowest_floor_mm", "narrowest passage 2 mm above the floor (mm)"),
        (axs[1, 2], "choanae_behind_tip_mm", "choanae behind the nose tip (mm)"),
    ):
        v = col(key)
        ax.hist(v, bins=20, color="tab:blue", alpha=0.7)
        ax.set_title(title, fontsize=9)
        if key == "narrowest_floor_mm":
            ax.axvline(2.0, color="r", lw=1, label="swab diameter 2 mm")
            ax.legend(fontsize=7)
    fig.suptitle(f"{len(rows)} imported noses. Data: {CREDIT}", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------
# the floor line of every case at a few forces


class FloorLineParams(SimOptions):
    """Each anatomy's floor line (2 mm above the palate, nostril chord to target chord) at each force."""

    anatomies: str = Field(
        "ns_*",
        min_length=1,
        max_length=20_000,
        pattern=r"^[A-Za-z0-9_.*,-]+$",
        description="Comma list of anatomy names; PREFIX_* picks every stored match.",
    )
    forces: list[float] = Field(
        [0.3, 0.6, 1.0], min_length=1, max_length=20, description="Insertion forces, N (0.001-1 each)."
    )
    limit: int | None = Field(None, ge=1, le=10_000, description="Only the first N anatomies (by name).")

    @field_validator("forces")
    @classmethod
    def _forces_in_range(cls, v):
        for f in v:
            if not (0.001 <= f <= LIMITS.max_force_N):
                raise ValueError(f"each force must be 0.001-{LIMITS.max_force_N:g} N, got {f:g}")
        return v


def _floor_case(opts, forces, *, should_stop=None, emit=None, progress=None) -> list[dict]:
    """One anatomy's floor line at every force (one batch; a map_tasks task)."""
    from ..anatomy.landmarks import floor_line
    from ..physics import simulate_batch

    anatomy, field, target, swab, contact = setup(opts)
    s, e = (np.asarray(x, float) for x in floor_line(anatomy.metadata))
    f = np.asarray(forces, float)
    res = simulate_batch(
        np.repeat(s[None], len(f), 0),
        np.repeat(e[None], len(f), 0),
        f,
        field=field,
        target=target,
        swab=swab,
        contact=contact,
        dt=opts.dt,
        max_step_travel=opts.max_step_travel,
        time_limit=opts.time_limit,
        stall_time=opts.stall_time,
        should_stop=should_stop,
    )
    axis = (e - s) / np.linalg.norm(e - s)
    tc = np.asarray(anatomy.target_ellipse.center, float)
    out = []
    for b, force in enumerate(f):
        r = res.row(b)
        tip = np.asarray(r["final_tip"], float)
        out.append(
            {
                "anatomy": opts.anatomy,
                "force_N": float(force),
                "reached": r["reached"],
                "escaped": r["escaped"],
                "success": bool(r["reached"] and not r["escaped"]),
                "tip_along_line_mm": round(float((tip - s) @ axis) * 1e3, 1),
                "line_mm": round(float(np.linalg.norm(e - s)) * 1e3, 1),
                "final_distance_mm": round(float(np.linalg.norm(tip - tc)) * 1e3, 2),
                "time_to_reach_s": r["time_to_reach_s"],
                "mean_strain_energy_J": r["mean_strain_energy_J"],
                "max_strain_energy_J": r["max_strain_energy_J"],
                "max_contact_force_N": r["max_contact_force_N"],
                "max_compression_mm": r["max_compression_mm"],
                "escape_reason": r["escape_reason"],
            }
        )
    return out


def floor_line_outcomes(p: FloorLineParams, client=None, progress=None) -> dict:
    """The floor line of each anatomy at each force: per case and force reached / escaped / success
    (reached without escaping), how far the tip got along the line, peak contact and compression;
    and the success count per force with a Wilson 95 % interval."""
    t0 = time.perf_counter()
    names = resolve_anatomies(p.anatomies)
    if p.limit:
        names = names[: p.limit]
    items = [(EngineOptions.of(p, anatomy=n), list(p.forces)) for n in names]
    per_case = map_tasks(_floor_case, items, client=client, progress=progress)
    rows = [r for case in per_case for r in case]
    by_force = []
    for f in p.forces:
        sel = [r for r in rows if r["force_N"] == f]
        k = sum(r["success"] for r in sel)
        lo, hi = wilson_interval(k, len(sel))
        by_force.append(
            {
                "force_N": f,
                "n": len(sel),
                "successes": int(k),
                "reached": sum(r["reached"] for r in sel),
                "escaped": sum(r["escaped"] for r in sel),
                "success_rate": k / len(sel),
                "wilson_95": [float(lo), float(hi)],
                "median_max_contact_force_N": float(np.median([r["max_contact_force_N"] for r in sel])),
            }
        )
    return {
        "anatomies": names,
        "forces": list(p.forces),
        "per_case": rows,
        "by_force": by_force,
        "line": "floor line: 2 mm above the palate plane, from the middle of the nostril ellipse's chord "
        "at that height to the middle of the target ellipse's chord (swabsim.anatomy.landmarks.floor_line)",
        "success": "reached the target without escaping",
        **run_record(p),
        "wall_s": round(time.perf_counter() - t0, 2),
        **({"credit": CREDIT} if any(map(is_nasalseg, names)) else {}),
    }


def is_nasalseg(name: str) -> bool:
    """Whether a stored anatomy was imported from a NasalSeg label volume (``PNNN_seg.nrrd``)."""
    from ..anatomy import get_anatomy

    try:
        f = (get_anatomy(name).metadata.get("source") or {}).get("file") or ""
    except Exception:
        return False
    return bool(re.match(r"^P\d{3}_seg\.nrrd$", Path(str(f)).name))


# ----------------------------------------------------------------------------------------------
# the job kinds


def api_check(kind_name: str, params) -> tuple[str, str] | None:
    """(field, message) if a ``population_import`` job would be bad input, else None (the CLI exits 2
    and the API answers 422 before the job is stored): the kind's ``check`` in the job-kind table."""
    try:
        files = list_volumes(params.folder)
        precheck(files[: params.limit] if params.limit else files, params.label)
    except ValueError as exc:
        text = str(exc)
        head, _, rest = text.partition(": ")
        return (head if rest and " " not in head else "input"), text
    return None


@kind("population_import", check=api_check)
def run_population_import(p: PopulationImportParams, *, progress, cancelled, client=None) -> JobOutput:
    res = import_population(
        p.folder,
        label=p.label,
        prefix=p.prefix,
        side=p.side,
        overwrite=p.overwrite,
        build_fields=p.build_fields,
        limit=p.limit,
        client=client,
        progress=lambda f: progress(f, "importing"),
        cancelled=cancelled,
    )
    return JobOutput(summary=res)
