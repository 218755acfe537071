"""COBYLA optimisation of the insertion line (paper section III), with typed history.

Parameterisation: x = (u_s, v_s, u_e, v_e), the in-disk coordinates of the start s on the nostril
ellipse S and of the end e on the target ellipse E (``Ellipse.point``; |(u, v)| <= 1 is the ellipse).
COBYLA (``scipy.optimize.minimize(method="COBYLA")``, PRIMA) minimises Algorithm 1's objective over x
with the two in-ellipse constraints 1 - u^2 - v^2 >= 0 and f_a fixed. COBYLA may step outside the
constraints while it explores; such an x is evaluated at its radial projection onto the disk, so every
simulated line is a physical one, and the record says ``feasible=False``.

By default COBYLA sees log10(objective) (``log_objective``): the same minimiser, but the linear
models are not wrecked by the 1000 J failure penalty next to energies of 1e-6 J. Histories and results
always carry the objective itself.

Several runs (k seeded starts, times the forces of ``forces``) are evaluated in lockstep: each run is a
COBYLA thread whose objective calls are gathered into one :func:`swabsim.physics.simulate_batch`, so
k runs cost little more than one. With a Dask client the runs are split over the workers (one lockstep
group each) and every evaluation still reaches ``iter_callback`` as it happens (through a Dask queue).

Every evaluation is an :class:`Evaluation` (frozen); ``iter_callback(evaluation)`` is the single feed
for progress bars, job progress and the viewer's history plot.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from . import figures
from .output import provenance
from .parallel import (
    anatomy_sha256,
    check_same_anatomy,
    dask_client,
    engine_options,
    evaluate_lines,
    map_tasks,
    n_workers,
    setup,
)
from .params import OptimizeParams
from .paths import describe_path, resolve_path
from .runner import JobCancelled, JobOutput, kind
from .summaries import OptimizeSummary

__all__ = [
    "Evaluation",
    "ForceOptimum",
    "OptimizeResult",
    "RunResult",
    "Status",
    "line_from_params",
    "optimize",
    "params_from_line",
    "run_optimize",
]


class Status(str, enum.Enum):
    """How a COBYLA run ended."""

    CONVERGED = "converged"  #: the trust region shrank to ``tol``
    MAX_EVALUATIONS = "max_evaluations"  #: ``max_evaluations`` used up
    STOPPED = "stopped"  #: any other PRIMA exit (rounding trouble, NaN model, ...); see ``message``


@dataclass(frozen=True)
class Evaluation:
    """One objective evaluation of one COBYLA run."""

    run: int
    """Run number (force index x starts + start index)."""
    index: int
    """Evaluation number within the run, from 0."""
    force_N: float
    """The fixed insertion force f_a, N."""
    params: tuple[float, float, float, float]
    """COBYLA's x = (u_s, v_s, u_e, v_e), in-disk units (may lie outside the disks)."""
    start: tuple[float, float, float]
    """Simulated start point s, m (x projected onto the nostril ellipse)."""
    end: tuple[float, float, float]
    """Simulated end point e, m (projected onto the target ellipse)."""
    objective: float
    """Algorithm 1: mean strain energy if reached, else the penalty 1000."""
    reached: bool
    """Whether the tip reached the target within the time limit."""
    mean_strain_energy_J: float
    """Time-averaged strain energy, J (also when not reached)."""
    feasible: bool
    """Whether x satisfied both in-ellipse constraints."""
    wall_time_s: float
    """Wall time of the engine call that evaluated it (shared by the lockstep batch), s."""
    batch_size: int
    """Insertions in that engine call."""
    best_objective: float
    """Lowest objective of this run so far, this evaluation included."""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> Evaluation:
        d = dict(d)
        for k in ("params", "start", "end"):
            d[k] = tuple(float(v) for v in d[k])
        return cls(**d)


@dataclass(frozen=True)
class RunResult:
    """One COBYLA run: where it started, how it ended, its best evaluation."""

    run: int
    force_N: float
    start_index: int
    x0: tuple[float, float, float, float]
    status: Status
    message: str
    evaluations: int
    best: Evaluation


@dataclass(frozen=True)
class ForceOptimum:
    """The best line found at one force (over all its runs), in points and in clinical terms."""

    force_N: float
    best: Evaluation
    clinical: dict = field(repr=False)
    """:func:`swabsim.studies.paths.describe_path` of the best line."""
    evaluations: int

    def to_json(self) -> dict:
        b = self.best
        return {
            "force_N": self.force_N,
            "reached": b.reached,
            "objective": b.objective,
            "mean_strain_energy_J": b.mean_strain_energy_J,
            "start": list(b.start),
            "end": list(b.end),
            "params": list(b.params),
            "pitch_deg": self.clinical["pitch_deg"],
            "yaw_deg": self.clinical["yaw_deg"],
            "offset_mm": self.clinical["offset_mm"],
            "offset_fraction_to_ala": self.clinical["offset_fraction_to_ala"],
            "length_m": self.clinical["length_m"],
            "evaluations": self.evaluations,
            "best_run": b.run,
            "best_evaluation": b.index,
        }


@dataclass(frozen=True)
class OptimizeResult:
    """Result of :func:`optimize`: one :class:`ForceOptimum` per force, every run, the whole history."""

    params: OptimizeParams
    optima: tuple[ForceOptimum, ...]
    runs: tuple[RunResult, ...]
    history: tuple[Evaluation, ...]
    wall_time_s: float

    @property
    def best(self) -> ForceOptimum:
        """The optimum with the lowest objective over the forces."""
        return min(self.optima, key=lambda o: o.best.objective)

    @property
    def evaluations(self) -> int:
        return len(self.history)

    def to_json(self) -> dict:
        """The ``swabsim optimize --json`` keys (see docs/studies.md)."""
        best = self.best.to_json()
        reached = [o for o in self.optima if o.best.reached]
        energies = [o.best.mean_strain_energy_J for o in reached]
        out = {
            **{
                k: best[k]
                for k in (
                    "reached",
                    "objective",
                    "mean_strain_energy_J",
                    "start",
                    "end",
                    "pitch_deg",
                    "yaw_deg",
                    "offset_mm",
                    "offset_fraction_to_ala",
                    "length_m",
                    "force_N",
                )
            },
            "evaluations": self.evaluations,
            "runs": [
                {
                    "run": r.run,
                    "force_N": r.force_N,
                    "start_index": r.start_index,
                    "x0": list(r.x0),
                    "status": r.status.value,
                    "message": r.message,
                    "evaluations": r.evaluations,
                    "objective": r.best.objective,
                    "reached": r.best.reached,
                }
                for r in self.runs
            ],
            "table": [o.to_json() for o in self.optima],
            "wall_time_s": self.wall_time_s,
        }
        if reached:
            out["average"] = {
                k: float(np.mean([o.clinical[k] for o in reached]))
                for k in ("pitch_deg", "yaw_deg", "offset_mm", "offset_fraction_to_ala")
            }
            out["energy_range_J"] = [float(min(energies)), float(max(energies))]
        else:
            out["average"] = None
            out["energy_range_J"] = None
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        h = self.history
        return {
            "history_run": np.array([e.run for e in h], int),
            "history_index": np.array([e.index for e in h], int),
            "history_force_N": np.array([e.force_N for e in h]),
            "history_params": np.array([e.params for e in h]).reshape(-1, 4),
            "history_start": np.array([e.start for e in h]).reshape(-1, 3),
            "history_end": np.array([e.end for e in h]).reshape(-1, 3),
            "history_objective": np.array([e.objective for e in h]),
            "history_reached": np.array([e.reached for e in h], bool),
            "history_energy_J": np.array([e.mean_strain_energy_J for e in h]),
            "history_feasible": np.array([e.feasible for e in h], bool),
            "history_wall_time_s": np.array([e.wall_time_s for e in h]),
            "optimum_force_N": np.array([o.force_N for o in self.optima]),
            "optimum_start": np.array([o.best.start for o in self.optima]).reshape(-1, 3),
            "optimum_end": np.array([o.best.end for o in self.optima]).reshape(-1, 3),
            "optimum_objective": np.array([o.best.objective for o in self.optima]),
        }


# -- parameterisation ------------------------------------------------------------------------------


def _project(uv: np.ndarray) -> tuple[np.ndarray, bool]:
    r = float(np.hypot(*uv))
    if r <= 1.0:
        return uv, True
    return uv / r, False


def line_from_params(anatomy, x) -> tuple[np.ndarray, np.ndarray, bool]:
    """x = (u_s, v_s, u_e, v_e) -> (start (3,), end (3,), feasible); infeasible halves are projected."""
    x = np.asarray(x, float).reshape(4)
    us, fs = _project(x[:2])
    ue, fe = _project(x[2:])
    return anatomy.nostril.point(us), anatomy.target_ellipse.point(ue), bool(fs and fe)


def params_from_line(anatomy, start, end) -> np.ndarray:
    """Inverse of :func:`line_from_params` for points on the ellipses' planes."""
    return np.concatenate([anatomy.nostril.coords(start), anatomy.target_ellipse.coords(end)])


_CONSTRAINTS = (
    {"type": "ineq", "fun": lambda x: 1.0 - x[0] ** 2 - x[1] ** 2},
    {"type": "ineq", "fun": lambda x: 1.0 - x[2] ** 2 - x[3] ** 2},
)


@dataclass(frozen=True)
class _RunSpec:
    run: int
    force_N: float
    start_index: int
    x0: tuple[float, float, float, float]


class _Abort(BaseException):
    """Unwinds a COBYLA thread when the lockstep group stops."""


def _status(res) -> Status:
    if res.status in (0, 1) and res.success:
        return Status.CONVERGED
    if res.status == 3:
        return Status.MAX_EVALUATIONS
    return Status.STOPPED


def _lockstep(p: OptimizeParams, specs: list[_RunSpec], *, should_stop=None, emit=None, progress=None):
    """Run the COBYLA runs of ``specs`` in lockstep in this process.

    Returns (list of RunResult as dicts-free objects, list of Evaluation). ``emit(evaluation.to_json())``
    is called for each evaluation as it happens (in run order within a batch)."""
    from scipy.optimize import minimize

    opts = engine_options(p)
    anatomy = setup(opts)[0]
    n = len(specs)
    should_stop = should_stop or (lambda: False)
    cond = threading.Condition()
    pending: dict[int, np.ndarray] = {}
    answers: dict[int, float] = {}
    state = {"alive": n, "abort": False}
    outcomes: dict[int, object] = {}
    errors: dict[int, BaseException] = {}
    history: list[Evaluation] = []
    per_run: list[list[Evaluation]] = [[] for _ in specs]
    counts = [0] * n
    finished = [False] * n

    def objective_for(i):
        def fun(x):
            with cond:
                if state["abort"]:
                    raise _Abort
                pending[i] = np.array(x, float)
                cond.notify_all()
                while i not in answers and not state["abort"]:
                    cond.wait()
                if state["abort"]:
                    raise _Abort
                return answers.pop(i)

        return fun

    def thread_main(i):
        try:
            outcomes[i] = minimize(
                objective_for(i),
                np.asarray(specs[i].x0, float),
                method="COBYLA",
                constraints=_CONSTRAINTS,
                options={"rhobeg": p.rhobeg, "tol": p.tol, "maxiter": p.max_evaluations},
            )
        except _Abort:
            pass
        except BaseException as exc:
            errors[i] = exc
        finally:
            with cond:
                state["alive"] -= 1
                finished[i] = True
                cond.notify_all()

    threads = [
        threading.Thread(target=thread_main, args=(i,), daemon=True, name=f"cobyla-{i}") for i in range(n)
    ]
    for t in threads:
        t.start()
    try:
        while True:
            with cond:
                cond.wait_for(lambda: state["alive"] == 0 or len(pending) >= state["alive"])
                if not pending:
                    break
                batch = sorted(pending.items())
                pending.clear()
            if should_stop():
                raise JobCancelled("cancelled")
            lines = [line_from_params(anatomy, x) for _, x in batch]
            res = evaluate_lines(
                opts,
                [s for s, _, _ in lines],
                [e for _, e, _ in lines],
                [specs[i].force_N for i, _ in batch],
                should_stop=should_stop,
            )
            wall = float(res["wall_time_s"])
            values = {}
            for j, ((i, x), (s, e, feas)) in enumerate(zip(batch, lines)):
                obj = float(res["objective"][j])
                prev = per_run[i][-1].best_objective if per_run[i] else math.inf
                ev = Evaluation(
                    run=specs[i].run,
                    index=counts[i],
                    force_N=specs[i].force_N,
                    params=tuple(map(float, x)),
                    start=tuple(map(float, s)),
                    end=tuple(map(float, e)),
                    objective=obj,
                    reached=bool(res["reached"][j]),
                    mean_strain_energy_J=float(res["mean_strain_energy_J"][j]),
                    feasible=feas,
                    wall_time_s=wall,
                    batch_size=len(batch),
                    best_objective=min(prev, obj),
                )
                counts[i] += 1
                per_run[i].append(ev)
                history.append(ev)
                if emit is not None:
                    emit(ev.to_json())
                values[i] = math.log10(max(obj, 1e-30)) if p.log_objective else obj
            if progress is not None:
                done = sum(1.0 if finished[i] else min(counts[i] / p.max_evaluations, 1.0) for i in range(n))
                progress(done / n)
            with cond:
                answers.update(values)
                cond.notify_all()
    except BaseException:
        with cond:
            state["abort"] = True
            cond.notify_all()
        for t in threads:
            t.join(timeout=10)
        raise
    for t in threads:
        t.join()
    if errors:
        raise next(iter(errors.values()))
    results = []
    for i, spec in enumerate(specs):
        evs = per_run[i]
        best = min(evs, key=lambda ev: ev.objective)
        out = outcomes[i]
        results.append(
            RunResult(
                run=spec.run,
                force_N=spec.force_N,
                start_index=spec.start_index,
                x0=spec.x0,
                status=_status(out),
                message=str(out.message),
                evaluations=len(evs),
                best=best,
            )
        )
    return results, history


def _group_task(p: OptimizeParams, specs: list[_RunSpec], *, should_stop=None, emit=None, progress=None):
    # a map_tasks task: one lockstep group on a worker (with the hash of the anatomy it simulated)
    runs, history = _lockstep(p, specs, should_stop=should_stop, emit=emit, progress=progress)
    return runs, history, anatomy_sha256(engine_options(p))


def _start_points(p: OptimizeParams, anatomy) -> list[tuple[float, float, float, float]]:
    """The k starting x: the initial path (or the ellipse centres), then seeded uniform in-disk points."""
    if p.initial is not None:
        s, e = resolve_path(anatomy, p.initial)
        x0 = params_from_line(anatomy, s, e)
    else:
        x0 = np.zeros(4)
    pts = [tuple(map(float, x0))]
    rng = np.random.default_rng(p.seed)
    for _ in range(p.starts - 1):
        r = np.sqrt(rng.random(2))
        t = 2 * np.pi * rng.random(2)
        pts.append((r[0] * np.cos(t[0]), r[0] * np.sin(t[0]), r[1] * np.cos(t[1]), r[1] * np.sin(t[1])))
    return [tuple(float(v) for v in x) for x in pts]


def optimize(
    params: OptimizeParams | dict | None = None,
    /,
    *,
    iter_callback: Callable[[Evaluation], None] | None = None,
    client=None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    **fields,
) -> OptimizeResult:
    """Optimise the insertion line with COBYLA (see the module docstring).

    ``params``: an :class:`~swabsim.studies.params.OptimizeParams` (or a dict, or its fields as keyword
    arguments: ``optimize(anatomy="bent_tube", force=0.08, starts=4)``). ``iter_callback(Evaluation)``
    is called once per evaluation, in order within each run. ``client``: a ``distributed.Client`` to
    spread runs over (None: in-process). ``cancelled()`` -> True stops with :class:`JobCancelled`."""
    if params is None:
        params = OptimizeParams(**fields)
    elif isinstance(params, dict):
        params = OptimizeParams.model_validate({**params, **fields})
    elif fields:
        params = params.model_copy(update=fields)
        params = OptimizeParams.model_validate(params.model_dump())
    p = params
    t0 = time.perf_counter()
    opts = engine_options(p)
    anatomy = setup(opts)[0]
    forces = list(p.forces) if p.forces else [p.force]
    x0s = _start_points(p, anatomy)
    specs = [
        _RunSpec(run=fi * len(x0s) + j, force_N=float(f), start_index=j, x0=x0)
        for fi, f in enumerate(forces)
        for j, x0 in enumerate(x0s)
    ]

    def on_message(msg):
        if iter_callback is not None:
            iter_callback(msg if isinstance(msg, Evaluation) else Evaluation.from_json(msg))

    with dask_client(client) as c:
        groups_n = 1 if c is None else min(len(specs), n_workers(c))
        if groups_n <= 1:
            c = None
        groups = [specs[g::groups_n] for g in range(groups_n)]
        parts = map_tasks(
            _group_task,
            [(p, g) for g in groups],
            client=c,
            weights=[len(g) for g in groups],
            progress=progress,
            cancelled=cancelled,
            on_message=on_message if iter_callback is not None else None,
        )
    check_same_anatomy(opts, [h for _, _, h in parts])
    runs = sorted((r for rs, _, _ in parts for r in rs), key=lambda r: r.run)
    history = tuple(sorted((e for _, hs, _ in parts for e in hs), key=lambda e: (e.run, e.index)))
    optima = []
    for f in forces:
        mine = [r for r in runs if r.force_N == float(f)]
        best = min((r.best for r in mine), key=lambda ev: (ev.objective, ev.run, ev.index))
        optima.append(
            ForceOptimum(
                force_N=float(f),
                best=best,
                clinical=describe_path(anatomy, best.start, best.end),
                evaluations=sum(r.evaluations for r in mine),
            )
        )
    return OptimizeResult(
        params=p,
        optima=tuple(optima),
        runs=tuple(runs),
        history=history,
        wall_time_s=time.perf_counter() - t0,
    )


@kind(
    "optimize",
    summary=OptimizeSummary,
    description="COBYLA-optimise the insertion line (Algorithm 1 objective)",
)
def run_optimize(p: OptimizeParams, *, progress, cancelled, client=None) -> JobOutput:
    anatomy = setup(engine_options(p))[0]
    n_runs = (len(p.forces) if p.forces else 1) * p.starts
    budget = n_runs * p.max_evaluations
    seen = {"n": 0, "best": math.inf}

    def feed(ev: Evaluation) -> None:  # the iter_callback feeds the job's progress
        seen["n"] += 1
        seen["best"] = min(seen["best"], ev.objective)
        progress(min(seen["n"] / budget, 0.99), f"evaluation {seen['n']}, best objective {seen['best']:.3g}")

    res = optimize(p, client=client, cancelled=cancelled, iter_callback=feed)
    progress(1.0, f"{res.evaluations} evaluations, best objective {res.best.best.objective:.3g}")
    summary = res.to_json()
    summary["provenance"] = provenance("optimize", p, anatomy)
    figs = {"history": figures.optimize_history(res)}
    if len(res.optima) > 1:
        figs["force_table"] = figures.optimize_force_table(res)
    return JobOutput(summary=summary, arrays=res.arrays(), figures=figs)
