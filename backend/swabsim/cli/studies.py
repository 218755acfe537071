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

from ._common import CLIError, emit, parse_vec3

__all__ = ["register"]

PAPER_FORCES = "0.02,0.04,0.06,0.08,0.10,0.12,0.14,0.16,0.18"


def _engine_flags(p) -> None:
    g = p.add_argument_group("engine")
    g.add_argument("--anatomy", default=None, help="anatomy name (default phantom)")
    g.add_argument("--field", default=None, choices=["grid", "exact", "analytic"], help="collision field")
    g.add_argument("--nodes", type=int, default=None, help="FEM nodes N (default 31)")
    g.add_argument("--length", type=float, default=None, help="free swab length, m (default 0.15)")
    g.add_argument("--dt", type=float, default=None, help="time step, s (default 1e-3)")
    g.add_argument("--time-limit", type=float, default=None, help="time limit, s (default 7)")
    g.add_argument("--contact-scheme", default=None, choices=["implicit", "explicit"])
    r = p.add_argument_group("run")
    r.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="Dask LocalCluster processes (default SWABSIM_WORKERS or the cores; 0/1: in-process)",
    )
    r.add_argument("--seed", type=int, default=None, help="random seed (default 0; recorded in the results)")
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


def _floats(text: str, field: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{field}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise CLIError(f"{field}: expected at least one number")
    return vals


def register(sub) -> None:
    p = sub.add_parser("optimize", help="COBYLA-optimise the insertion line (Algorithm 1 objective)")
    _engine_flags(p)
    _path_flags(p, "first start (default: the ellipse centres)")
    g = p.add_argument_group("optimisation")
    g.add_argument("--force", type=float, default=None, help="fixed insertion force, N (default 0.08)")
    g.add_argument(
        "--forces",
        default=None,
        metavar="F1,F2,..",
        help=f"optimise once per force and tabulate ('paper' = {PAPER_FORCES})",
    )
    g.add_argument("--starts", type=int, default=None, help="multi-start count k (seeded; default 1)")
    g.add_argument("--max-evaluations", type=int, default=None, help="per run (default 300)")
    g.add_argument("--rhobeg", type=float, default=None, help="initial step, in-disk units (default 0.3)")
    g.add_argument("--tol", type=float, default=None, help="final trust radius, in-disk units (default 1e-3)")
    g.add_argument("--linear-objective", action="store_true", help="COBYLA sees the objective, not its log10")
    p.set_defaults(func=_run, kind="optimize")

    p = sub.add_parser("sweep", help="force sweep: success rate and contact forces against f_a (Fig. 3, 4)")
    _engine_flags(p)
    g = p.add_argument_group("sweep")
    g.add_argument("--samples", type=int, default=None, help="insertions (default 4000)")
    g.add_argument("--force-min", type=float, default=None, help="N (default 0.001)")
    g.add_argument("--force-max", type=float, default=None, help="N (default 0.2)")
    g.add_argument("--bins", type=int, default=None, help="force bins (default 10)")
    p.set_defaults(func=_run, kind="sweep")

    p = sub.add_parser("perturb", help="objective contours about an optimum (Fig. 7, 8)")
    _engine_flags(p)
    _path_flags(p, "centre (s*, e*) (default: optimise first)")
    g = p.add_argument_group("perturbation")
    g.add_argument(
        "--center-from",
        default=None,
        metavar="FILE",
        help="take (s*, e*) from an optimize summary.json (its best line, or --force's row)",
    )
    g.add_argument("--force", type=float, default=None, help="N (default 0.08)")
    g.add_argument("--grid", type=int, default=None, help="points per axis (default 80)")
    g.add_argument(
        "--modes", default=None, help="comma list of rotate_start,rotate_end,translate (default all)"
    )
    g.add_argument("--span-deg", type=float, default=None, help="rotation half-range, deg (default 3)")
    g.add_argument("--span-mm", type=float, default=None, help="translation half-range, mm (default 3)")
    p.set_defaults(func=_run, kind="perturb")

    p = sub.add_parser("spans", help="convex hulls of reaching lines per force bound (Fig. 6)")
    _engine_flags(p)
    g = p.add_argument_group("spans")
    g.add_argument("--samples", type=int, default=None, help="insertions (default 4000)")
    g.add_argument(
        "--thresholds", default=None, metavar="T1,T2,..", help="force bounds, N (default 0.015,0.025,0.05)"
    )
    g.add_argument("--force-min", type=float, default=None, help="N (default 0.001)")
    g.add_argument("--force-max", type=float, default=None, help="N (default: the largest threshold)")
    g.add_argument(
        "--optimized",
        action="append",
        default=None,
        metavar="FILE",
        help="optimize summary.json whose optimum lines (every force of its table) get a hull",
    )
    g.add_argument(
        "--from-sweep",
        default=None,
        metavar="DIR",
        help="use the lines of a finished `swabsim sweep --out DIR` (no new simulations; its "
        "anatomy, engine options and seed)",
    )
    p.set_defaults(func=_run, kind="spans")


def _put(d: dict, key: str, value) -> None:
    if value is not None:
        d[key] = value


def _path_from_flags(args, field: str) -> dict | None:
    if args.start is None:
        if args.end is not None or args.pitch is not None or args.yaw is not None:
            raise CLIError(f"{field}: --start is required with --end or --pitch/--yaw")
        return None
    spec = {"start": parse_vec3(args.start, "start")}
    if args.end is not None:
        spec["end"] = parse_vec3(args.end, "end")
    _put(spec, "pitch_deg", args.pitch)
    _put(spec, "yaw_deg", args.yaw)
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
    d: dict = {}
    for key in ("anatomy", "field", "nodes", "length", "dt", "time_limit", "contact_scheme", "seed"):
        _put(d, key, getattr(args, key))
    k = args.kind
    if k == "optimize":
        _put(d, "force", args.force)
        if args.forces is not None:
            d["forces"] = _floats(PAPER_FORCES if args.forces == "paper" else args.forces, "forces")
        for key in ("starts", "max_evaluations", "rhobeg", "tol"):
            _put(d, key, getattr(args, key))
        if args.linear_objective:
            d["log_objective"] = False
        _put(d, "initial", _path_from_flags(args, "initial"))
    elif k == "sweep":
        for key in ("samples", "force_min", "force_max", "bins"):
            _put(d, key, getattr(args, key))
    elif k == "perturb":
        for key in ("force", "grid", "span_deg", "span_mm"):
            _put(d, key, getattr(args, key))
        if args.modes is not None:
            d["modes"] = [m.strip() for m in args.modes.split(",") if m.strip()]
        center = _path_from_flags(args, "center")
        if args.center_from is not None:
            if center is not None:
                raise CLIError("center: give --center-from or --start/--end/--pitch/--yaw, not both")
            lines = _load_optimum_lines(args.center_from, "center-from")
            doc = json.loads(Path(args.center_from).read_text())
            if args.force is not None and doc.get("table"):
                row = min(lines, key=lambda r: abs((r["force_N"] or 0.0) - args.force))
            else:
                row = {"start": doc["start"], "end": doc["end"]}
            center = {"start": tuple(row["start"]), "end": tuple(row["end"])}
        _put(d, "center", center)
    elif k == "spans":
        for key in ("samples", "force_min", "force_max"):
            _put(d, key, getattr(args, key))
        if args.thresholds is not None:
            d["thresholds"] = _floats(args.thresholds, "thresholds")
        if args.optimized:
            d["optimized"] = [
                {"start": ln["start"], "end": ln["end"]}
                for f in args.optimized
                for ln in _load_optimum_lines(f, "optimized")
            ]
    return d


@contextlib.contextmanager
def _client(workers: int | None):
    """A Dask client for ``--workers`` (None: in-process for 0/1 workers)."""
    from ..settings import get_settings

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
            rise = g["max_log10_rise_within_radius"]
            lines.append(
                f"  {m:<13} reached {g['reached_fraction']:.2f}; within {g['rise_radius']:g} {g['unit']}: "
                f"max rise {('%.2f' % rise) if rise is not None else '-'} decades, "
                f"{g['unreached_fraction_within_radius']:.2f} not reaching"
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
    from ..studies.output import write_output
    from ..studies.params import JOB_MODELS
    from ..studies.runner import run_job

    if args.kind == "spans" and args.from_sweep is not None:
        return _spans_from_sweep(args)
    params = JOB_MODELS[args.kind].model_validate(_params(args))  # exit 2 on bad input, before any cluster
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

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
            n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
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
    from ..studies.output import write_output
    from ..studies.spans import spans_from_sweep

    given = [
        f
        for f in (
            "anatomy",
            "field",
            "nodes",
            "length",
            "dt",
            "time_limit",
            "contact_scheme",
            "seed",
            "samples",
            "force_min",
            "force_max",
        )
        if getattr(args, f) is not None
    ]
    if given:
        raise CLIError(f"from-sweep: the sweep fixes {', '.join(given)}; drop those flags")
    thresholds = _floats(args.thresholds, "thresholds") if args.thresholds is not None else None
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
