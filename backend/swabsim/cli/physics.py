"""``swabsim simulate`` (one insertion, Algorithm 1) and ``swabsim verify`` (the model against
analytic results)."""

from __future__ import annotations

import json
import sys

import numpy as np
from tqdm import tqdm

from ..studies import kinds
from ..studies.params import SimulateParams
from ..studies.runner import run_job
from ._common import CLIError, emit
from ._kinds import add_model_flags, model_values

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
    "max_compression_mm",
    "escaped",
    "wall_time_s",
)


def register(sub) -> None:
    k = kinds.get("simulate")
    p = sub.add_parser("simulate", help=k.description)
    add_model_flags(p, k.params, group_title="insertion")
    p.add_argument("--trace", default=None, metavar="FILE", help="write the playback trace (.json or .npz)")
    p.add_argument(
        "--robot",
        default=None,
        metavar="FILE",
        help="write the trajectory for a robot program (JSON: the controller, the commanded and simulated "
        "grasp motion, the predicted grasp force; docs/controllers.md)",
    )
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
    params = SimulateParams.model_validate(model_values(args, SimulateParams))
    kinds.check_job("simulate", params)  # unknown anatomy, a swab too wide, a line off the ellipses: exit 2
    bar = _bar(args.json)
    out = run_job("simulate", params, progress=lambda f, m: bar(f))
    bar(None)
    summary = out.summary
    if args.trace:
        _write_trace(args.trace, out)
    if args.robot:
        with open(args.robot, "wb") as fh:
            fh.write(out.files["trajectory.json"])
    text = "\n".join(f"{k:24s} {summary[k]}" for k in SIM_KEYS)
    for line in _remarks(summary):
        text += "\n" + line
    emit(summary, args.json, text)
    return 0


def _remarks(summary: dict) -> list[str]:
    """One line each for what a reader of the table must not miss: an escape, a run the stall stop
    ended, a start in the wall."""
    out = []
    if summary.get("escaped"):
        t = summary.get("escape_time_s")
        when = f" at {t:.3f} s" if t is not None else ""
        out.append(f"ESCAPED{when}: {summary.get('escape_reason')}")
    ts = summary.get("stopped_stalled_s")
    if ts is not None:
        out.append(
            f"stalled: the stall stop ended the run at {ts:.3f} s (its grasp had not advanced 10 um for "
            "stall_time); scored as not arriving, statistics carried on at their means over the stall"
        )
    ov = summary.get("start_overlap_mm") or 0.0
    if ov > 0.0:
        out.append(
            f"start: the tip's sphere starts {ov:.3f} mm inside tissue (a start near the nostril ellipse's "
            "rim); the first steps push it out"
        )
    return out


def _bar(quiet: bool):
    if quiet or not sys.stderr.isatty():
        return lambda f: None
    bar = tqdm(total=100, desc="simulate", unit="%", file=sys.stderr, leave=False)

    def update(f):
        if f is None:
            bar.close()
            return
        bar.n = int(100 * f)
        bar.refresh()

    return update


def _write_trace(path: str, out) -> None:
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
