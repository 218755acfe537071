"""Robust optimisation: one insertion in clinical terms, applied to every anatomy through its own
landmarks, optimised over a set of anatomies.

The path (pitch_deg, yaw_deg, offset_fraction) is turned into a line per anatomy:

- entry: on the nostril ellipse's chord at the floor line's height (2 mm above the palate plane,
  :func:`swabsim.anatomy.landmarks.floor_line`), ``offset_fraction`` of the way from its medial end
  (the columella side) to its lateral end (the ala side); 0.5 is the floor line's start;
- direction: ``pitch_deg`` to the palate plane (negative = down) and ``yaw_deg`` to the septum plane
  (positive = toward it), in the anatomy's clinical frame (:func:`swabsim.studies.paths.clinical_frame`);
  the line ends where it meets the target ellipse's plane.

Each anatomy's line is simulated at ``force`` (one insertion per anatomy: anatomies have different
collision fields, so one batch cannot hold two of them; the anatomies run as parallel tasks on the
worker pool). A case succeeds if the tip reached the target without escaping (a run flagged
``escaped`` went through a wall: a failure, even if its tip then reached the target). Score per
anatomy: log10 of the paper's objective (the mean strain energy, J) on a success; 3 + (the final
tip's distance to the target centre)/(0.1 m) (at most 4) if the swab stopped short; 4 if it escaped;
so that a failure is always worse than any success, a nearer stop better than a farther one, and an
escape worst. The robust objective is the mean score: it ranks the highest success rate first, then
the lowest mean strain energy. Two optimisers over the bounds pitch, yaw in [-20, 20] deg and
offset in [0.05, 0.95], each spending ``max_evaluations`` paths:

- ``cobyla`` (the default): COBYLA (scipy) over scaled variables (10 deg, 10 deg, 0.25 per unit),
  one path at a time, so every evaluation sets up every anatomy again (2-4 s each for a NasalSeg
  case's grid and mucosa map, as long as its insertion);
- ``rounds``: ``rounds`` rounds of a seeded Latin hypercube of paths, the first over the whole box
  (with the start path), each next one in a box ``ROUND_SHRINK`` (0.3) times smaller around the
  best so far; every round is one batch of all its paths per anatomy (set up once per round, and the
  batched engine gives each row the bits of a single run), so a round of 16 paths costs about one
  set-up and 16 row-insertions per case instead of 16 set-ups. The summary also gives a
risk measure of the successes: ``cvar_strain_energy_J``, the mean of the highest
``1 - CVAR_ALPHA`` (20 %) of their mean strain energies (CVaR at 80 %; at least one case).

Held-out check: with ``holdout`` > 0 the cases are split (seeded) into training and test
(``train_limit``: the optimisation uses a seeded subset of at most that many training cases, when all
of them would take too long; the test cases stay the same); the optimum on the training cases is
scored on the test cases, with a Wilson 95 % interval of the success rate,
beside two reference paths scored on the same test cases (``held_out.references``): clinical advice
(along the floor, parallel to the palate, slightly toward the septum: :data:`CLINICAL_ADVICE`) and
the paper's single-cavity optimum in the same terms (:data:`PAPER_OPTIMUM`).
"""

from __future__ import annotations

import csv
import io
import time
from typing import Literal

import numpy as np
from pydantic import Field

from .kinds import check_swab_fits, kind
from .parallel import map_tasks, setup
from .params import LIMITS, EngineOptions, SimOptions
from .paths import clinical_frame
from .population import CREDIT, PopulationError, distinct_anatomies, is_nasalseg, resolve_anatomies
from .runner import JobCancelled, JobOutput
from .simulate_job import controller_params, run_record
from .sweep import wilson_interval

__all__ = [
    "CLINICAL_ADVICE",
    "PAPER_OPTIMUM",
    "RobustError",
    "RobustParams",
    "case_line",
    "cvar",
    "robust",
    "run_robust",
    "split_cases",
]

BOUNDS = {"pitch_deg": (-20.0, 20.0), "yaw_deg": (-20.0, 20.0), "offset_fraction": (0.05, 0.95)}
SCALE = np.array([10.0, 10.0, 0.25])
FLOOR_ABOVE_M = 2e-3
CLINICAL_ADVICE = {
    "pitch_deg": 0.0,
    "yaw_deg": 5.0,
    "offset_fraction": 0.5,
}  # along the floor, parallel to the palate, slightly toward the septum
PAPER_OPTIMUM = {
    "pitch_deg": -0.25,
    "yaw_deg": 1.63,
    "offset_fraction": 0.33,
}  # the paper's optimum (one mean CT cavity): 0.25 deg down, 1.63 deg to the septum, entry ~1/3 to the ala
CVAR_ALPHA = 0.8
ROUND_SHRINK = 0.3  # each round of the rounds method searches a box this much smaller
ESCAPED_SCORE = 4.0


class RobustError(ValueError):
    """Bad input for a robust study (one line naming the field)."""


class RobustParams(SimOptions):
    """One insertion in clinical terms (pitch to the palate, yaw to the septum, entry from the columella
    toward the ala) optimised over several anatomies for the highest success rate, then the lowest
    mean strain energy; or, with evaluate_only, a given path scored on them."""

    anatomies: str = Field(
        ...,
        min_length=1,
        max_length=20_000,
        pattern=r"^[A-Za-z0-9_.*,-]+$",
        description="Comma list of anatomy names; PREFIX_* picks every stored match.",
    )
    force: float = Field(0.3, ge=0.001, le=LIMITS.max_force_N, description="Insertion force, N.")
    evaluate_only: bool = Field(False, description="Score the given path only (no optimisation).")
    pitch_deg: float = Field(
        0.0, ge=-20.0, le=20.0, description="Pitch to the palate, deg (start or scored)."
    )
    yaw_deg: float = Field(0.0, ge=-20.0, le=20.0, description="Yaw to the septum, deg, + toward it.")
    offset_fraction: float = Field(0.5, ge=0.0, le=1.0, description="Entry: columella 0 .. ala 1.")
    max_evaluations: int = Field(
        40, ge=3, le=LIMITS.max_evaluations, description="Paths evaluated on the cases (the budget)."
    )
    method: Literal["cobyla", "rounds"] = Field(
        "cobyla",
        description="cobyla: one path at a time; rounds: batches of paths (a seeded design that shrinks "
        "around the best), one batch per case per round.",
    )
    rounds: int = Field(3, ge=1, le=10, description="Rounds of the rounds method (the budget split evenly).")
    holdout: float = Field(0.0, ge=0.0, le=0.9, description="Fraction of the cases held out for testing.")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="Seed of the train/test split.")
    train_limit: int | None = Field(
        None,
        ge=1,
        le=10_000,
        description="Optimise on at most N of the training cases (a seeded subset; the held-out cases stay).",
    )
    references: bool = Field(
        True,
        description="With holdout: also score clinical advice and the paper's optimum on the held-out cases.",
    )


def _chord_ends(meta: dict, z0: float):
    """The nostril ellipse's chord at height z0 (clinical frame): (medial end, lateral end)."""
    from ..anatomy.landmarks import _chord_midpoint

    e = meta["nostril"]
    c = np.asarray(e["center"], float)
    a0, a1 = (np.asarray(x, float) for x in e["axes"])
    s0, s1 = (float(x) for x in e["semi_axes"])
    mid = _chord_midpoint(e, z0)
    # the chord's direction: horizontal within the ellipse's plane
    n = np.asarray(e["normal"], float)
    d = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(d) < 1e-9:
        d = a1
    d = d / np.linalg.norm(d)
    # solve |(mid + t d - c) in ellipse coordinates| = 1 for t
    r = mid - c
    u0, w0 = r @ a0 / s0, r @ a1 / s1
    du, dw = d @ a0 / s0, d @ a1 / s1
    A, B, C = du * du + dw * dw, 2 * (u0 * du + w0 * dw), u0 * u0 + w0 * w0 - 1.0
    disc = max(B * B - 4 * A * C, 0.0)
    t1, t2 = (-B - np.sqrt(disc)) / (2 * A), (-B + np.sqrt(disc)) / (2 * A)
    p1, p2 = mid + t1 * d, mid + t2 * d
    medial = np.asarray(meta.get("medial_direction", [0.0, -1.0, 0.0]), float)
    return (p1, p2) if (p1 - p2) @ medial > 0 else (p2, p1)


def case_line(anatomy, pitch_deg: float, yaw_deg: float, offset_fraction: float):
    """(start, end) in the anatomy's frame (m) for the clinical path, or None if it misses the target plane."""
    meta = anatomy.metadata
    pal = meta["palate_plane"]
    z0 = float(np.asarray(pal["point"], float) @ np.asarray(pal["normal"], float)) + FLOOR_ABOVE_M
    med_end, lat_end = _chord_ends(meta, z0)
    start = med_end + float(offset_fraction) * (lat_end - med_end)
    d = clinical_frame(anatomy).direction(pitch_deg, yaw_deg)
    tgt = anatomy.target_ellipse
    denom = d @ np.asarray(tgt.normal, float)
    if abs(denom) < 1e-9:
        return None
    t = ((np.asarray(tgt.center, float) - start) @ np.asarray(tgt.normal, float)) / denom
    if t <= 0:
        return None
    return start, start + t * d


def _eval_case(opts, thetas, force, *, should_stop=None, emit=None, progress=None) -> list[dict]:
    """One anatomy (``opts``: its EngineOptions), several paths ``thetas`` [(pitch, yaw, fraction)]
    (a map_tasks task): one batch of insertions, one row per path (reached, escaped, success,
    objective, strain energy, peak contact, final distance, the line). The anatomy is set up once for
    all the paths, and a batch gives each row the bits of a single run (the engine's guarantee)."""
    from ..physics import simulate_batch

    name = opts.anatomy
    anatomy, field, target, swab, contact = setup(opts)
    lines = [case_line(anatomy, *(float(x) for x in th)) for th in thetas]
    out: list[dict | None] = [None] * len(lines)
    for i, line in enumerate(lines):
        if line is None:
            out[i] = {
                "anatomy": name,
                "reached": False,
                "escaped": False,
                "success": False,
                "objective": 1000.0,
                "final_distance_mm": 100.0,
                "mean_strain_energy_J": None,
                "note": "the line never meets the target plane",
            }
    run = [i for i, line in enumerate(lines) if line is not None]
    if run:
        starts = np.array([lines[i][0] for i in run])
        ends = np.array([lines[i][1] for i in run])
        try:
            res = simulate_batch(
                starts,
                ends,
                np.full(len(run), float(force)),
                field=field,
                target=target,
                swab=swab,
                contact=contact,
                dt=opts.dt,
                max_step_travel=opts.max_step_travel,
                time_limit=opts.time_limit,
                stall_time=opts.stall_time,
                should_stop=should_stop,
                controller=controller_params(opts),
            )
        except InterruptedError:
            raise JobCancelled("cancelled") from None
        centre = np.asarray(anatomy.target_ellipse.center)
        for b, i in enumerate(run):
            row = res.row(b)
            dist = float(np.linalg.norm(np.asarray(res.final_tip[b]) - centre))
            out[i] = {
                "anatomy": name,
                "reached": row["reached"],
                "escaped": row["escaped"],
                "success": bool(row["reached"] and not row["escaped"]),
                "objective": row["objective"],
                "mean_strain_energy_J": row["mean_strain_energy_J"],
                "max_contact_force_N": row["max_contact_force_N"],
                "max_compression_mm": row["max_compression_mm"],
                "escape_reason": row["escape_reason"],
                "time_to_reach_s": row["time_to_reach_s"],
                "final_distance_mm": round(dist * 1e3, 2),
                "start": starts[b].tolist(),
                "end": ends[b].tolist(),
            }
    return out


def _score(r) -> float:
    if r.get("success", r["reached"]):
        return float(np.log10(max(r["objective"], 1e-30)))
    if r.get("escaped"):
        return ESCAPED_SCORE
    return 3.0 + min(float(r["final_distance_mm"]), 100.0) / 100.0


def cvar(values, alpha: float = CVAR_ALPHA) -> float | None:
    """The mean of the highest ``1 - alpha`` share of ``values`` (at least one); None if empty."""
    v = np.sort(np.asarray([x for x in values if x is not None], float))[::-1]
    if not len(v):
        return None
    k = max(1, int(np.ceil((1.0 - alpha) * len(v) - 1e-9)))
    return float(v[:k].mean())


def evaluate_many(
    names, thetas, p: RobustParams, client=None, cancelled=None, progress=None
) -> list[list[dict]]:
    """Every path of ``thetas`` on every anatomy of ``names``: one task (one batch) per anatomy;
    returns, per path, its rows in the order of ``names``."""
    thetas = [tuple(float(x) for x in th) for th in thetas]
    items = [(EngineOptions.of(p, anatomy=n), thetas, p.force) for n in names]
    try:
        per_case = map_tasks(_eval_case, items, client=client, cancelled=cancelled, progress=progress)
    except NotImplementedError as exc:
        raise RobustError(f"tissue: {exc}".splitlines()[0]) from None
    return [[case[k] for case in per_case] for k in range(len(thetas))]


def evaluate(names, theta, p: RobustParams, client=None, cancelled=None) -> list[dict]:
    """One path on every anatomy of ``names`` (rows in that order)."""
    return evaluate_many(names, [theta], p, client=client, cancelled=cancelled)[0]


def round_design(center, half_widths, n: int, seed: int, round_index: int) -> np.ndarray:
    """``n`` paths (n, 3) of one round of the ``rounds`` method: a Latin hypercube design (seeded by
    ``seed`` and the round) over the box ``center +- half_widths``, clipped to :data:`BOUNDS`."""
    from scipy.stats import qmc

    lo = np.array([BOUNDS[k][0] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
    hi = np.array([BOUNDS[k][1] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
    c, h = np.asarray(center, float), np.asarray(half_widths, float)
    box_lo, box_hi = np.maximum(c - h, lo), np.minimum(c + h, hi)
    u = qmc.LatinHypercube(d=3, seed=np.random.default_rng([seed, 2, round_index])).random(n)
    return box_lo + u * (box_hi - box_lo)


PER_ANATOMY_KEYS = (
    "anatomy",
    "reached",
    "escaped",
    "success",
    "objective",
    "final_distance_mm",
    "mean_strain_energy_J",
    "max_contact_force_N",
    "max_compression_mm",
    "escape_reason",
    "start",
    "end",
)


def _summary(rows, theta) -> dict:
    ok = [r for r in rows if r.get("success", r["reached"])]
    e = [r["mean_strain_energy_J"] for r in ok]
    lo_w, hi_w = wilson_interval(len(ok), len(rows))
    return {
        "pitch_deg": round(float(theta[0]), 3),
        "yaw_deg": round(float(theta[1]), 3),
        "offset_fraction": round(float(theta[2]), 4),
        "success_rate": len(ok) / len(rows),
        "successes": len(ok),
        "n": len(rows),
        "wilson_95": [float(lo_w), float(hi_w)],
        "reached": sum(1 for r in rows if r["reached"]),
        "escaped": sum(1 for r in rows if r.get("escaped")),
        "mean_strain_energy_J": float(np.mean(e)) if e else None,
        "cvar_strain_energy_J": cvar(e),
        "per_anatomy": [{k: r.get(k) for k in PER_ANATOMY_KEYS} for r in rows],
    }


def split_cases(names, holdout: float, seed: int, train_limit: int | None = None):
    """(train, test, number of training cases before ``train_limit``): ``round(holdout * n)`` cases
    (at least 1, at most n - 1) held out by a permutation seeded with ``seed``; with ``train_limit``
    a subset of the training cases drawn from the seed's second stream. Each list in name order."""
    names = list(names)
    train, test = list(names), []
    if holdout > 0:
        if len(names) < 2:
            raise RobustError("holdout: needs at least two anatomies")
        rng = np.random.default_rng(seed)
        order = list(rng.permutation(len(names)))
        n_test = min(max(1, round(holdout * len(names))), len(names) - 1)
        test = [names[i] for i in sorted(order[:n_test])]
        train = [names[i] for i in sorted(order[n_test:])]
    train_all = len(train)
    if train_limit is not None and len(train) > train_limit:
        rng = np.random.default_rng([seed, 1])  # the subset: its own stream of the seed
        train = sorted(rng.choice(train, size=train_limit, replace=False).tolist())
    return train, test, train_all


def _case_bests(train, history) -> list[dict]:
    """Per training case, over every path the optimiser tried: how many succeeded there, and the
    case's own best of them (lowest score; a lower bound of what optimising on that case alone
    would find)."""
    out = []
    for i, name in enumerate(train):
        rows = [(h["theta"], h["rows"][i]) for h in history]
        theta, r = min(rows, key=lambda t: _score(t[1]))
        out.append(
            {
                "anatomy": name,
                "paths_tried": len(rows),
                "paths_succeeded": sum(1 for _, x in rows if x["success"]),
                "best_theta": [round(float(x), 4) for x in theta],
                "best_success": bool(r["success"]),
                "best_mean_strain_energy_J": r["mean_strain_energy_J"] if r["success"] else None,
                "best_score": _score(r),
            }
        )
    return out


def robust(p: RobustParams, client=None, progress=None, cancelled=None) -> dict:
    """Optimise (or, with ``evaluate_only``, score) one clinical path over ``p.anatomies``."""
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    names, duplicates = distinct_anatomies(resolve_anatomies(p.anatomies))
    progress = progress or (lambda f, m="": None)
    train, test, train_all = split_cases(names, p.holdout, p.seed, p.train_limit)
    theta0 = np.array([p.pitch_deg, p.yaw_deg, p.offset_fraction], float)
    history: list[dict] = []

    class _Budget(Exception):
        """The evaluation budget is spent (COBYLA itself needs a budget of at least 5)."""

    def record(theta, rows, round_index=None):
        j = float(np.mean([_score(r) for r in rows]))
        history.append(
            {
                "theta": [float(x) for x in theta],
                "score": j,
                "success_rate": sum(r["success"] for r in rows) / len(rows),
                "round": round_index,
                "rows": rows,
            }
        )
        return j

    def run(theta):
        if not p.evaluate_only and len(history) >= p.max_evaluations:
            raise _Budget
        j = record(theta, evaluate(train, theta, p, client=client, cancelled=cancelled))
        progress(min(len(history) / (1 if p.evaluate_only else p.max_evaluations), 0.99), "evaluating")
        return j

    share = 0.9 if test else 1.0  # of the progress bar for the optimisation
    if p.evaluate_only:
        run(theta0)
        best = history[0]
    elif p.method == "rounds":
        sizes = [
            p.max_evaluations // p.rounds + (1 if r < p.max_evaluations % p.rounds else 0)
            for r in range(p.rounds)
        ]
        lo = np.array([BOUNDS[k][0] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
        hi = np.array([BOUNDS[k][1] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
        center, half = np.clip(theta0, lo, hi), hi - lo  # round 0: the whole box around the start
        done = 0
        for r, n in enumerate(s_ for s_ in sizes if s_ > 0):
            cands = round_design(center, half * ROUND_SHRINK**r, n, p.seed, r)
            if r == 0:
                cands[0] = center  # the start path is a candidate
            rows_per = evaluate_many(
                train,
                cands,
                p,
                client=client,
                cancelled=cancelled,
                progress=lambda f, _d=done, _n=n, _r=r: progress(
                    share * (_d + f * _n) / p.max_evaluations, f"round {_r + 1} of {len(sizes)}"
                ),
            )
            for th, rows in zip(cands, rows_per):
                record(th, rows, r)
            done += n
            center = np.asarray(min(history, key=lambda h: h["score"])["theta"])
        best = min(history, key=lambda h: h["score"])
    else:
        lo = np.array([BOUNDS[k][0] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
        hi = np.array([BOUNDS[k][1] for k in ("pitch_deg", "yaw_deg", "offset_fraction")])
        x0 = np.clip(theta0, lo, hi) / SCALE
        cons = [{"type": "ineq", "fun": (lambda x, i=i: x[i] - lo[i] / SCALE[i])} for i in range(3)] + [
            {"type": "ineq", "fun": (lambda x, i=i: hi[i] / SCALE[i] - x[i])} for i in range(3)
        ]
        try:
            minimize(
                lambda x: run(x * SCALE),
                x0,
                method="COBYLA",
                constraints=cons,
                options={"rhobeg": 0.5, "maxiter": max(p.max_evaluations, 5), "tol": 1e-3},
            )
        except _Budget:
            pass
        best = min(history, key=lambda h: h["score"])
    out = _summary(best["rows"], best["theta"])
    if not p.evaluate_only:
        out["train_cases"] = _case_bests(train, history)
        out["train_reachable"] = sum(1 for c in out["train_cases"] if c["paths_succeeded"])
    out.update(
        {
            "evaluations": len(history),
            "score": best["score"],
            "anatomies": names,
            "duplicates_dropped": duplicates,  # the same airway surface as an earlier case: counted once
            "train": train,
            "train_available": train_all,
            "train_limit": p.train_limit,
            "force_N": p.force,
            "seed": p.seed,
            "time_limit": p.time_limit,
            "objective_note": "success: reached without escaping; score per anatomy: log10(mean strain "
            "energy J) on a success, 3 + final distance to the target / 0.1 m if stopped short, 4 if "
            "escaped; the optimum minimises the mean score; cvar_strain_energy_J: the mean of the "
            "highest 20 % of the successes' mean strain energies",
            "method": "evaluate_only" if p.evaluate_only else p.method,
            "history": [{k: h[k] for k in ("theta", "score", "success_rate", "round")} for h in history],
        }
    )
    if test:
        refs_in = (
            (("clinical_advice", CLINICAL_ADVICE), ("paper_optimum", PAPER_OPTIMUM)) if p.references else ()
        )
        ref_thetas = [[ref["pitch_deg"], ref["yaw_deg"], ref["offset_fraction"]] for _, ref in refs_in]
        # the optimum and the reference paths in one batch per held-out case
        all_rows = evaluate_many(
            test,
            [best["theta"], *ref_thetas],
            p,
            client=client,
            cancelled=cancelled,
            progress=lambda f: progress(share + (1 - share) * f, "held-out cases"),
        )
        rows = all_rows[0]
        held = _summary(rows, best["theta"])
        out["held_out"] = {
            "anatomies": test,
            "success_rate": held["success_rate"],
            "successes": held["successes"],
            "reached": held["reached"],
            "escaped": held["escaped"],
            "n": held["n"],
            "wilson_95": held["wilson_95"],
            "mean_strain_energy_J": held["mean_strain_energy_J"],
            "cvar_strain_energy_J": held["cvar_strain_energy_J"],
            "score": float(np.mean([_score(r) for r in rows])),
            "per_anatomy": held["per_anatomy"],
        }
        if refs_in:
            refs = {}
            for (ref_name, _), theta, r_rows in zip(refs_in, ref_thetas, all_rows[1:]):
                summ = _summary(r_rows, theta)
                summ["score"] = float(np.mean([_score(r) for r in r_rows]))
                refs[ref_name] = summ
            out["held_out"]["references"] = refs
    out.update(run_record(p))  # the tissue and swab the run used
    if any(map(is_nasalseg, names)):
        out["credit"] = CREDIT
    out["wall_time_s"] = round(time.perf_counter() - t0, 2)
    progress(1.0, "done")
    return out


def check(kind_name: str, p) -> tuple[str, str] | None:
    """The kind's pre-run check: every anatomy known (exit 2 / HTTP 422 naming ``anatomies``) and the
    swab fitting each one's nostril (naming ``swab_radius``)."""
    from ..anatomy import get_anatomy

    try:
        names = resolve_anatomies(p.anatomies)
    except PopulationError as exc:
        return "anatomies", str(exc)
    for n in names:
        check_swab_fits(get_anatomy(n), p.swab_radius)
    return None


CASE_COLUMNS = (
    "anatomy", "set", "path", "reached", "escaped", "success", "objective", "final_distance_mm",
    "mean_strain_energy_J", "max_contact_force_N", "max_compression_mm", "escape_reason",
)  # fmt: skip


def cases_csv(summary: dict) -> str:
    """One row per case and scored path of a robust summary (``cases.csv`` beside ``summary.json``):
    the path's training (or all) cases, its held-out cases, and the reference paths' held-out rows."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CASE_COLUMNS)
    held = summary.get("held_out") or {}
    train = "train" if held else "all"
    blocks = [
        (train, "optimum" if summary.get("train_cases") is not None else "path", summary.get("per_anatomy"))
    ]
    blocks.append(
        ("held out", "optimum" if summary.get("train_cases") is not None else "path", held.get("per_anatomy"))
    )
    for name, ref in (held.get("references") or {}).items():
        blocks.append(("held out", name, (ref or {}).get("per_anatomy")))
    for group, path, rows in blocks:
        for r in rows or ():
            w.writerow([group if c == "set" else path if c == "path" else r.get(c) for c in CASE_COLUMNS])
    return out.getvalue()


@kind("robust", check=check)
def run_robust(p: RobustParams, *, progress, cancelled, client=None) -> JobOutput:
    summary = robust(p, client=client, progress=progress, cancelled=cancelled)
    return JobOutput(summary=summary, files={"cases.csv": cases_csv(summary).encode()})
