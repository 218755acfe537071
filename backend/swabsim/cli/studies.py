"""``swabsim optimize | sweep | perturb | spans``: the studies of the paper's results section.

Every command runs its job kind through :func:`swabsim.studies.runner.run_job` (the same code as a
service job), on a Dask LocalCluster of ``--workers K`` processes (one thread each; default
``SWABSIM_WORKERS`` or the core count; ``--workers 0`` or ``1`` runs in-process; with
``SWABSIM_DASK_SCHEDULER`` set and no ``--workers``, on that scheduler). A tqdm bar goes to stderr,
``--json`` prints the summary on stdout and ``--out DIR`` writes summary.json, arrays.npz,
figures/*.png and files/* (docs/studies.md lists the keys).

Paths may be given as two points (``--start X,Y,Z --end X,Y,Z``, metres) or as a start point and
clinical angles (``--start X,Y,Z --pitch DEG --yaw DEG``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from pathlib import Path

from tqdm import tqdm

from ..settings import get_settings
from ..studies import kinds
from ..studies.output import write_output
from ..studies.params import SpansParams
from ..studies.runner import run_job
from ..studies.spans import spans_from_sweep
from ._common import CLIError, emit, parse_vec3
from ._kinds import add_model_flags, flag_name, model_values

__all__ = ["register"]

#: the study commands of this module, in help order (their help is the kind's description in the table;
#: other study kinds of the table get a generated command, see :func:`register_remaining`)
STUDY_COMMANDS = ("optimize", "sweep", "perturb", "spans")


def _run_flags(p) -> None:
    r = p.add_argument_group("run")
    r.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="Dask LocalCluster processes (default SWABSIM_WORKERS or the cores; 0/1: in-process)",
    )
    r.add_argument(
        "--out", default=None, metavar="DIR", help="write summary.json, arrays.npz, figures/, files/"
    )
    r.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    r.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _path_flags(p, what: str) -> None:
    g = p.add_argument_group(what)
    g.add_argument("--start", default=None, metavar="X,Y,Z", help="start point on the nostril ellipse, m")
    g.add_argument("--end", default=None, metavar="X,Y,Z", help="end point on the target ellipse, m")
    g.add_argument("--pitch", type=float, default=None, metavar="DEG", help="pitch to the palate (- = down)")
    g.add_argument("--yaw", type=float, default=None, metavar="DEG", help="yaw to the septum (+ = to septum)")


def register_kind_command(sub, name: str, help_text: str | None = None):
    """A command for job kind ``name`` with its flags generated from the kind's parameter model
    (:mod:`._kinds`), the run flags, and ``--start/--end/--pitch/--yaw`` for its first path field;
    runs through :func:`swabsim.studies.runner.run_job`. Returns the parser (to add more flags)."""
    k = kinds.get(name)
    p = sub.add_parser(name, help=help_text or k.description or name)
    add_model_flags(p, k.params, group_title=name)
    nested = [f for f in k.path_fields if f and f != "optimized"]
    if nested:
        _path_flags(p, f"{nested[0]} (a path; default: see the kind)")
    _run_flags(p)
    p.set_defaults(func=_run, kind=name, path_field=nested[0] if nested else None)
    return p


def register(sub) -> None:
    register_kind_command(sub, "optimize")
    register_kind_command(sub, "sweep")
    p = register_kind_command(sub, "perturb")
    p.add_argument(
        "--center-from",
        default=None,
        metavar="FILE",
        help="take (s*, e*) from an optimize summary.json (its best line, or --force's row)",
    )
    p = register_kind_command(sub, "spans")
    p.add_argument(
        "--optimized",
        action="append",
        default=None,
        metavar="FILE",
        help="optimize summary.json whose optimum lines (every force of its table) get a hull",
    )
    p.add_argument(
        "--from-sweep",
        default=None,
        metavar="DIR",
        help="use the lines of a finished `swabsim sweep --out DIR` (no new simulations; its "
        "anatomy, engine options and seed)",
    )


def register_remaining(sub) -> None:
    """A generated command for every study kind of the table that simulates and has no command yet
    (called after all groups)."""
    for name, k in kinds.load().items():
        if name not in sub.choices and k.simulates and not k.interactive:
            register_kind_command(sub, name)


def _path_from_flags(args, field: str) -> dict | None:
    if args.start is None:
        if args.end is not None or args.pitch is not None or args.yaw is not None:
            raise CLIError(f"{field}: --start is required with --end or --pitch/--yaw")
        return None
    spec = {"start": parse_vec3(args.start, "start")}
    if args.end is not None:
        spec["end"] = parse_vec3(args.end, "end")
    if args.pitch is not None:
        spec["pitch_deg"] = args.pitch
    if args.yaw is not None:
        spec["yaw_deg"] = args.yaw
    return spec


def _load_optimum_lines(path: str, field: str) -> list[dict]:
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise CLIError(f"{field}: cannot read {path!r} ({exc})") from None
    rows = doc.get("table") or ([doc] if "start" in doc else [])
    lines = [
        {"start": tuple(r["start"]), "end": tuple(r["end"]), "force_N": r.get("force_N")}
        for r in rows
        if r.get("start") is not None and r.get("end") is not None
    ]
    if not lines:
        raise CLIError(f"{field}: {path!r} is not an optimize summary (no start/end)")
    return lines


def _params(args) -> dict:
    d = model_values(args, kinds.get(args.kind).params)
    if args.path_field:
        spec = _path_from_flags(args, args.path_field)
        if args.kind == "perturb" and args.center_from is not None:
            if spec is not None:
                raise CLIError("center: give --center-from or --start/--end/--pitch/--yaw, not both")
            lines = _load_optimum_lines(args.center_from, "center-from")
            doc = json.loads(Path(args.center_from).read_text())
            force = d.get("force")
            if force is not None and doc.get("table"):
                row = min(lines, key=lambda r: abs((r["force_N"] or 0.0) - force))
            else:
                row = {"start": doc["start"], "end": doc["end"]}
            spec = {"start": tuple(row["start"]), "end": tuple(row["end"])}
        if spec is not None:
            d[args.path_field] = spec
    if args.kind == "spans" and args.optimized:
        d["optimized"] = [
            {"start": ln["start"], "end": ln["end"]}
            for f in args.optimized
            for ln in _load_optimum_lines(f, "optimized")
        ]
    return d


@contextlib.contextmanager
def _client(workers: int | None):
    """A Dask client for ``--workers`` (None: in-process for 0/1 workers)."""
    s = get_settings()
    if workers is None and s.dask_scheduler:
        from distributed import Client

        with Client(s.dask_scheduler) as c:
            yield c
        return
    n = workers if workers is not None else (s.workers or os.cpu_count() or 1)
    if n < 0:
        raise CLIError(f"workers: must be >= 0, got {n}")
    if n <= 1:
        yield None
        return
    from distributed import Client, LocalCluster

    quiet = max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    for name in (
        "distributed",
        "distributed.scheduler",
        "distributed.nanny",
        "distributed.core",
        "distributed.worker",
        "distributed.http.proxy",
        "distributed.diskutils",
    ):
        logging.getLogger(name).setLevel(quiet)
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            scheduler_kwargs={"dashboard": False},
            silence_logs=quiet,
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


def _text(kind: str, s: dict) -> str:
    if kind not in STUDY_COMMANDS:
        return json.dumps(s, indent=2, default=str)
    if kind == "optimize":
        lines = [
            f"optimum at f_a = {s['force_N']:g} N: reached={s['reached']} objective={s['objective']:.4g} J "
            f"({s['evaluations']} evaluations)",
            f"  pitch {s['pitch_deg']:+.2f} deg (- = down), yaw {s['yaw_deg']:+.2f} deg (+ = to septum), "
            f"entry {s['offset_mm']:.2f} mm from the columella ({s['offset_fraction_to_ala']:.2f} of the way to "
            f"the ala)",
        ]
        if len(s["table"]) > 1:
            lines.append("  force_N  reached  energy_J    pitch_deg  yaw_deg  offset_mm")
            for r in s["table"]:
                lines.append(
                    f"  {r['force_N']:<8.3g} {r['reached']!s:<8} {r['objective']:<11.4g} "
                    f"{r['pitch_deg']:+9.2f} {r['yaw_deg']:+8.2f} {r['offset_mm']:9.2f}"
                )
        return "\n".join(lines)
    if kind == "sweep":
        lines = [
            f"{s['samples']} insertions, success {s['success_rate']:.3f}; plateau "
            f"{s['plateau_success_rate']:.3f}, 90 % of it at f_a = {s['force_at_90pct_plateau_N']} N",
            "  force_N          n     success  95% CI (Wilson)   contact force q1/med/q3 (N)",
        ]
        for b in s["bins"]:
            q = b["contact_force_quartiles_N"]
            qs = "/".join(f"{v:.3g}" for v in q) if q else "-"
            rate = "-" if b["success_rate"] is None else f"{b['success_rate']:.3f}"
            lines.append(
                f"  {b['force_min_N']:.3f}-{b['force_max_N']:.3f}  {b['n']:<5} {rate:<8} "
                f"[{b['ci_low']:.3f}, {b['ci_high']:.3f}]    {qs}"
            )
        return "\n".join(lines)
    if kind == "perturb":
        lines = [
            f"centre objective {next(iter(s['modes'].values()))['center_objective']:.4g} J at f_a = "
            f"{s['force_N']:g} N"
        ]
        for m, g in s["modes"].items():
            rise, unreached = g["max_log10_rise_within_radius"], g["unreached_fraction_within_radius"]
            lines.append(
                f"  {m:<13} reached {g['reached_fraction']:.2f}; within {g['rise_radius']:g} {g['unit']}: "
                f"max rise {f'{rise:.2f}' if rise is not None else '-'} decades, "
                f"{f'{unreached:.2f}' if unreached is not None else '-'} not reaching"
            )
        return "\n".join(lines)
    lines = [f"{s['samples']} insertions, {s['reached']} reached"]
    for sp in s["spans"]:
        vol = sp["volume_m3"]
        lines.append(
            f"  {sp['name']:<16} {sp['lines']:>5} lines  volume "
            f"{(vol * 1e9) if vol is not None else float('nan'):.1f} mm^3"
        )
    return "\n".join(lines)


def _run(args) -> int:
    if args.kind == "spans" and args.from_sweep is not None:
        return _spans_from_sweep(args)
    params = kinds.get(args.kind).params.model_validate(
        _params(args)
    )  # exit 2 on bad input, before any cluster
    kinds.check_job(args.kind, params)  # the anatomy's checks (the API's too): exit 2, before any cluster
    bar = None
    if not args.no_progress:
        bar = tqdm(
            total=1000,
            file=sys.stderr,
            desc=args.kind,
            leave=False,
            mininterval=0.5,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}",
        )

    def progress(fraction: float, message: str) -> None:
        if bar is not None:
            n = round(1000 * min(max(fraction, 0.0), 1.0))
            bar.set_postfix_str(message, refresh=False)
            bar.update(max(n - bar.n, 0))  # redraws at most every mininterval

    workers = args.workers
    if args.kind == "optimize" and params.starts * len(params.forces or [params.force]) == 1:
        workers = 0  # one COBYLA run is sequential: no cluster to start
    try:
        with _client(workers) as client:
            out = run_job(args.kind, params, progress=progress, client=client)
    finally:
        if bar is not None:
            bar.close()
    if args.out:
        written = write_output(out, args.out)
        print(f"swabsim {args.kind}: wrote {len(written)} files to {args.out}", file=sys.stderr)
    emit(out.summary, args.json, _text(args.kind, out.summary))
    return 0


def _spans_from_sweep(args) -> int:
    given = model_values(args, SpansParams)
    thresholds = given.pop("thresholds", None)
    if given:
        flags = ", ".join(flag_name(f) for f in given)
        raise CLIError(f"from-sweep: the sweep fixes {flags}; drop those flags")
    optimized = [
        {"start": ln["start"], "end": ln["end"]}
        for f in (args.optimized or [])
        for ln in _load_optimum_lines(f, "optimized")
    ]
    out = spans_from_sweep(args.from_sweep, thresholds=thresholds, optimized=optimized)
    if args.out:
        written = write_output(out, args.out)
        print(f"swabsim spans: wrote {len(written)} files to {args.out}", file=sys.stderr)
    emit(out.summary, args.json, _text("spans", out.summary))
    return 0
