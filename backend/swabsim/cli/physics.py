"""``swabsim simulate`` (one insertion, Algorithm 1) and ``swabsim verify`` (the model against
analytic results)."""

from __future__ import annotations

import json
import sys

from ._common import CLIError, emit, parse_vec3

__all__ = ["register"]

SIM_KEYS = (
    "reached",
    "time_to_reach_s",
    "mean_strain_energy_J",
    "objective",
    "max_contact_force_N",
    "mean_contact_force_N",
    "contact_count",
    "steps",
    "wall_time_s",
)


def register(sub) -> None:
    p = sub.add_parser("simulate", help="simulate one insertion (Algorithm 1)")
    p.add_argument(
        "--anatomy", default="phantom", help="anatomy name (default phantom; `swabsim anatomy list`)"
    )
    p.add_argument(
        "--start", required=True, metavar="X,Y,Z", help="tip start point on the nostril ellipse, m"
    )
    p.add_argument("--end", default=None, metavar="X,Y,Z", help="point on the target ellipse, m")
    p.add_argument(
        "--pitch", type=float, default=None, metavar="DEG", help="instead of --end: pitch to the palate"
    )
    p.add_argument(
        "--yaw", type=float, default=None, metavar="DEG", help="instead of --end: yaw to the septum"
    )
    p.add_argument("--force", type=float, required=True, help="insertion force f_a, N")
    p.add_argument("--time-limit", type=float, default=7.0, help="s (default 7)")
    p.add_argument("--nodes", type=int, default=31, help="FEM nodes N (default 31)")
    p.add_argument("--length", type=float, default=0.15, help="free swab length L, m (default 0.15)")
    p.add_argument("--dt", type=float, default=1e-3, help="time step, s (default 1e-3)")
    p.add_argument("--field", default=None, choices=["grid", "exact", "analytic"], help="collision field")
    p.add_argument("--contact-scheme", default="implicit", choices=["implicit", "explicit"])
    p.add_argument(
        "--no-path-check",
        action="store_true",
        help="allow a start off the nostril ellipse or an end off the target ellipse",
    )
    p.add_argument("--trace", default=None, metavar="FILE", help="write the playback trace (.json or .npz)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_simulate)

    v = sub.add_parser("verify", help="check the model against analytic beam results")
    v.add_argument("--json", action="store_true", help="print the rows as JSON")
    v.add_argument("--only", action="append", default=None, metavar="CHECK", help="run only these checks")
    v.set_defaults(func=_verify)

    w = sub.add_parser(
        "warmup", help="compile the engine's kernels into numba's on-disk cache (10-20 s once)"
    )
    w.set_defaults(func=_warmup)


def _warmup(args) -> int:
    from ..physics.warmup import warmup

    print(f"engine kernels ready ({warmup():.1f} s)")
    return 0


def _simulate(args) -> int:
    from ..studies.params import SimulateParams
    from ..studies.runner import run_job

    start = parse_vec3(args.start, "start")
    end = parse_vec3(args.end, "end") if args.end is not None else None
    if end is None and (args.pitch is None or args.yaw is None):
        raise CLIError("end: give --end X,Y,Z, or both --pitch and --yaw")
    params = SimulateParams(
        anatomy=args.anatomy,
        start=start,
        end=end,
        pitch_deg=args.pitch,
        yaw_deg=args.yaw,
        force=args.force,
        time_limit=args.time_limit,
        nodes=args.nodes,
        length=args.length,
        dt=args.dt,
        field=args.field,
        contact_scheme=args.contact_scheme,
        check_path=not args.no_path_check,
    )
    from ..anatomy import get_anatomy

    get_anatomy(params.anatomy)  # unknown names: one-line error before any work
    bar = _bar(args.json)
    out = run_job("simulate", params, progress=lambda f, m: bar(f))
    bar(None)
    summary = out.summary
    if args.trace:
        _write_trace(args.trace, out)
    text = "\n".join(f"{k:24s} {summary[k]}" for k in SIM_KEYS)
    emit(summary, args.json, text)
    return 0


def _bar(quiet: bool):
    if quiet or not sys.stderr.isatty():
        return lambda f: None
    from tqdm import tqdm

    bar = tqdm(total=100, desc="simulate", unit="%", file=sys.stderr, leave=False)

    def update(f):
        if f is None:
            bar.close()
            return
        bar.n = int(100 * f)
        bar.refresh()

    return update


def _write_trace(path: str, out) -> None:
    import numpy as np

    if path.endswith(".npz"):
        np.savez_compressed(path, **out.arrays)
    elif path.endswith(".json"):
        with open(path, "wb") as fh:
            fh.write(out.files["trace.json"])
    else:
        raise CLIError("trace: file name must end in .json or .npz")


def _verify(args) -> int:
    from ..physics.verify import CHECKS, run_verification

    unknown = set(args.only or []) - set(CHECKS)
    if unknown:
        raise CLIError(f"only: unknown checks {sorted(unknown)}; known: {sorted(CHECKS)}")
    names = args.only or list(CHECKS)
    rows = []
    if args.json or not sys.stderr.isatty():
        rows = run_verification(only=names)
    else:
        from tqdm import tqdm

        for name in tqdm(names, desc="verify", file=sys.stderr, leave=False):
            rows += run_verification(only=[name])
    if args.json:
        json.dump(
            [
                {k: r[k] for k in ("quantity", "analytic", "model", "rel_error", "passed", "tolerance")}
                for r in rows
            ],
            sys.stdout,
            indent=2,
        )
        sys.stdout.write("\n")
    else:
        w = max(len(r["quantity"]) for r in rows)
        print(f"{'quantity':{w}s} {'analytic':>13s} {'model':>13s} {'rel_error':>10s} {'tol':>8s} pass")
        for r in rows:
            print(
                f"{r['quantity']:{w}s} {r['analytic']:13.6g} {r['model']:13.6g} {r['rel_error']:10.2e} "
                f"{r['tolerance']:8.0e} {'yes' if r['passed'] else 'NO'}"
            )
    return 0 if all(r["passed"] for r in rows) else 1
