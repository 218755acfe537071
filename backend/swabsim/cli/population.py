"""``swabsim population import | report`` and ``swabsim robust``: a population of real noses.

``population import DIR --label 3,4,5 --prefix ns`` imports every label volume of a folder in
parallel on a Dask LocalCluster of ``--workers`` processes (default 2), with a tqdm bar on stderr,
and prints {"imported": [...], "refused": [{"file", "reason"}]}. ``population report`` tabulates the
landmark figures of the imported cases (JSON, CSV, PNG distributions). (``swabsim robust`` is the
command generated from the ``robust`` job kind, :mod:`swabsim.studies.robust`.)
Results from NasalSeg must be credited: "NasalSeg, Zhang Y. et al. 2024, CC BY 4.0".
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from ..studies.population import (
    FloorLineParams,
    PopulationError,
    floor_line_outcomes,
    import_population,
    list_volumes,
    population_report,
    precheck,
    report_csv,
    report_figure,
    resolve_anatomies,
)
from ._common import CLIError, emit
from ._kinds import add_model_flags, model_values
from .studies import _client

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("population", help="import and report a population of label volumes")
    psub = p.add_subparsers(dest="population_command", required=True, metavar="ACTION")

    q = psub.add_parser("import", help="import every label volume (.nii, .nii.gz, .nrrd) of a folder")
    q.add_argument("folder")
    q.add_argument("--label", default="3,4,5", help="label N, a comma list (default 3,4,5) or 'all'")
    q.add_argument("--prefix", default="ns", help="anatomy names PREFIX_STEM (default ns)")
    q.add_argument("--side", choices=["right", "left"], default="right")
    q.add_argument(
        "--workers", type=int, default=2, help="Dask worker processes (default 2; 0/1: in-process)"
    )
    q.add_argument("--limit", type=int, default=None, help="only the first N volumes (sorted by name)")
    q.add_argument("--overwrite", action="store_true", help="replace stored anatomies of the same names")
    q.add_argument("--no-fields", action="store_true", help="do not build the collision grids now")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_import)

    q = psub.add_parser("report", help="landmark figures per imported case, as JSON, CSV and plots")
    q.add_argument("--prefix", default="ns")
    q.add_argument("--json", action="store_true")
    q.add_argument("--csv", action="store_true", help="print CSV instead")
    q.add_argument("--plot", default=None, metavar="PNG", help="write the distribution plots here")
    q.set_defaults(func=_report)

    q = psub.add_parser(
        "floor", help="each case's floor line at a few forces: reached, escaped, how far, peak contact"
    )
    add_model_flags(q, FloorLineParams, group_title="floor line")
    q.add_argument(
        "--workers", type=int, default=2, help="Dask worker processes (default 2; 0/1: in-process)"
    )
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_floor)


def _bar(total_desc: str):
    """(a tqdm bar on stderr in per mille, the progress(fraction) callback that moves it)."""
    bar = tqdm(total=1000, desc=total_desc, file=sys.stderr, unit="‰", leave=False)
    last = [0]

    def progress(f):
        n = round(1000 * f)
        bar.update(n - last[0])
        last[0] = n

    return bar, progress


def _import(args) -> int:
    if args.workers < 0:
        raise CLIError(f"workers: must be >= 0, got {args.workers}")
    if args.limit is not None and args.limit < 1:
        raise CLIError("limit: must be >= 1")
    folder = Path(args.folder)
    try:  # bad input first: before any cluster is started
        files = list_volumes(folder)
        precheck(files[: args.limit] if args.limit else files, args.label)
    except PopulationError as exc:
        raise CLIError(str(exc)) from None
    bar, progress = _bar("population import")
    try:
        with _client(args.workers) as client:
            res = import_population(
                folder,
                label=args.label,
                prefix=args.prefix,
                side=args.side,
                overwrite=args.overwrite,
                build_fields=not args.no_fields,
                limit=args.limit,
                client=client,
                progress=progress,
            )
    except PopulationError as exc:
        raise CLIError(str(exc)) from None
    finally:
        bar.close()
    text = "\n".join(
        [
            f"{r['name']:16s} {r['nostril_to_target_mm']:6.1f} mm  {r['seconds']:5.1f} s"
            for r in res["imported"]
        ]
        + [f"REFUSED {r['file']}: {r['reason']}" for r in res["refused"]]
        + [
            f"DUPLICATE {d['name']}: the same airway surface as {d['duplicate_of']} (studies count it once)"
            for d in res.get("duplicates", [])
        ]
        + [
            (
                f"{len(res['imported'])} imported ({res['plausible']} with nostril-to-target in "
                f"{res['plausible_range_mm'][0]:g}-{res['plausible_range_mm'][1]:g} mm), "
                f"{len(res['refused'])} refused, median {res['median_seconds']} s per case. "
                f"Data: {res['credit']}"
            )
        ]
    )
    emit(res, args.json, text)
    return 0


def _report(args) -> int:
    try:
        rep = population_report(args.prefix)
    except PopulationError as exc:
        raise CLIError(str(exc)) from None
    if args.plot:
        Path(args.plot).write_bytes(report_figure(rep))
    if args.csv:
        sys.stdout.write(report_csv(rep))
        return 0
    s = rep["summary"]
    text = "\n".join(
        [
            f"{k:24s} median {v['median']:8.2f}  5-95 % {v['p5']:.2f}-{v['p95']:.2f}  (n {v['n']})"
            for k, v in s.items()
        ]
        + [f"Data: {rep['credit']}"]
    )
    emit(rep, args.json, text)
    return 0


def _floor(args) -> int:
    p = FloorLineParams(**model_values(args, FloorLineParams))
    try:
        resolve_anatomies(p.anatomies)
    except PopulationError as exc:
        raise CLIError(str(exc)) from None
    bar, progress = _bar("floor lines")
    try:
        with _client(args.workers) as client:
            res = floor_line_outcomes(p, client=client, progress=progress)
    finally:
        bar.close()
    lines = [
        f"{r['anatomy']:14s} {r['force_N']:4.2f} N  "
        + ("REACHED" if r["success"] else "escaped" if r["escaped"] else "stopped")
        + f"  tip {r['tip_along_line_mm']:5.1f} of {r['line_mm']:.1f} mm  peak {r['max_contact_force_N']:.2f} N"
        for r in res["per_case"]
    ]
    lines += [
        f"{b['force_N']:g} N: {b['successes']}/{b['n']} reached without escaping (Wilson 95 % "
        f"{b['wilson_95'][0]:.2f}-{b['wilson_95'][1]:.2f}), {b['escaped']} escaped"
        for b in res["by_force"]
    ]
    lines.append(f"tissue {res['tissue']['law']}." + (f" Data: {res['credit']}" if "credit" in res else ""))
    emit(res, args.json, "\n".join(lines))
    return 0
