"""COBYLA optimisation: parameterisation, history records, lockstep multi-start, forces table, Dask."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.studies.optimize import (
    Evaluation,
    Status,
    line_from_params,
    optimize,
    params_from_line,
)
from swabsim.studies.params import OptimizeParams
from swabsim.studies.paths import describe_path
from swabsim.studies.runner import JobCancelled

from .conftest import FAST, simulate_alone


def test_line_parameterisation_round_trip_and_projection():
    a = get_anatomy("bent_tube")
    x = np.array([0.3, -0.4, -0.5, 0.2])
    s, e, feasible = line_from_params(a, x)
    assert feasible
    np.testing.assert_allclose(params_from_line(a, s, e), x, atol=1e-12)
    s2, _e2, feasible = line_from_params(a, [3.0, 4.0, 0.0, 0.0])  # outside the nostril ellipse
    assert not feasible
    np.testing.assert_allclose(a.nostril.coords(s2), [0.6, 0.8], atol=1e-12)  # radial projection
    assert a.nostril.contains(s2, tol=1e-9)[0]


@pytest.fixture(scope="module")
def single_run():
    seen = []
    res = optimize(force=0.08, max_evaluations=25, seed=0, iter_callback=seen.append, **FAST)
    return res, seen


def test_history_is_recorded_once_per_evaluation(single_run):
    res, seen = single_run
    assert len(seen) == len(res.history) == res.evaluations == res.runs[0].evaluations
    assert 6 <= res.evaluations <= 25
    assert [e.index for e in res.history] == list(range(res.evaluations))
    assert [e.objective for e in seen] == [e.objective for e in res.history]
    best = [e.best_objective for e in res.history]
    assert all(b2 <= b1 for b1, b2 in itertools.pairwise(best))
    assert best[-1] == min(e.objective for e in res.history)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.history[0].objective = 0.0
    assert isinstance(res.runs[0].status, Status)
    # the first evaluation is the default start: both ellipse centres
    assert res.history[0].params == (0.0, 0.0, 0.0, 0.0)


def test_optimum_improves_on_the_centre_line_and_is_reproducible(single_run):
    res, _ = single_run
    first = res.history[0]
    best = res.best.best
    assert first.reached and best.reached
    assert best.objective <= first.objective
    a = get_anatomy("bent_tube")
    assert a.nostril.contains(np.array(best.start), tol=1e-9)[0]
    assert a.target_ellipse.contains(np.array(best.end), tol=1e-9)[0]
    # the recorded objective is the engine's for that line
    again = simulate_alone(OptimizeParams(**FAST), best.start, best.end)
    assert again.objective == pytest.approx(best.objective, rel=1e-9)


def test_summary_keys_and_clinical_description(single_run):
    res, _ = single_run
    js = res.to_json()
    for key in (
        "reached",
        "objective",
        "mean_strain_energy_J",
        "start",
        "end",
        "pitch_deg",
        "yaw_deg",
        "offset_mm",
        "evaluations",
        "offset_fraction_to_ala",
        "table",
        "runs",
    ):
        assert key in js
    a = get_anatomy("bent_tube")
    d = describe_path(a, js["start"], js["end"])
    assert js["pitch_deg"] == pytest.approx(d["pitch_deg"], abs=1e-12)
    assert js["yaw_deg"] == pytest.approx(d["yaw_deg"], abs=1e-12)
    # bent tube: the target lies 7.5 deg above the nostril (the exit of a 15 deg bend)
    assert -5.0 < js["pitch_deg"] < 15.0
    assert js["offset_mm"] == pytest.approx(
        np.linalg.norm(np.array(js["start"]) - [0, 2e-3, 0]) * 1e3, rel=1e-12
    )
    arrays = res.arrays()
    assert arrays["history_params"].shape == (res.evaluations, 4)
    assert arrays["history_objective"].tolist() == [e.objective for e in res.history]


def _bowl(aim_s, aim_e):
    """A batch-independent stand-in for the engine: a smooth bowl in the in-disk coordinates with
    its minimum at (aim_s, aim_e), reached within 0.9 of it (else the penalty)."""
    a = get_anatomy("bent_tube")

    def evaluate(opts, starts, ends, forces, should_stop=None, progress=None):
        us = a.nostril.coords(np.asarray(starts))
        ue = a.target_ellipse.coords(np.asarray(ends))
        d2 = ((us - aim_s) ** 2).sum(-1) + ((ue - aim_e) ** 2).sum(-1)
        energy = 1e-6 * (1.0 + d2) * np.asarray(forces) / 0.08
        reached = d2 < 0.81
        return {
            "objective": np.where(reached, energy, 1000.0),
            "reached": reached,
            "mean_strain_energy_J": energy,
            "wall_time_s": np.asarray(0.0),
        }

    return evaluate


def test_lockstep_multistart_equals_separate_runs(monkeypatch):
    import swabsim.studies.optimize as opt

    monkeypatch.setattr(opt, "evaluate_lines", _bowl(np.array([0.3, -0.2]), np.array([-0.1, 0.4])))
    both = optimize(force=0.08, starts=3, max_evaluations=40, seed=4, **FAST)
    assert len(both.runs) == 3
    p = OptimizeParams(force=0.08, max_evaluations=40, **FAST)
    for run in both.runs:
        # the same start point exactly (COBYLA breaks ties on penalty plateaus by the last bits of x)
        spec = opt._RunSpec(run=run.run, force_N=0.08, start_index=run.start_index, x0=run.x0)
        _, alone = opt._lockstep(p, [spec])
        mine = [ev for ev in both.history if ev.run == run.run]
        assert len(alone) == len(mine)
        np.testing.assert_array_equal([ev.params for ev in alone], [ev.params for ev in mine])
        np.testing.assert_array_equal([ev.objective for ev in alone], [ev.objective for ev in mine])
    assert both.best.best.objective == min(r.best.objective for r in both.runs)
    assert max(ev.batch_size for ev in both.history) == 3  # each round was one engine call
    # the runs that reached the bowl converge to its minimum
    for run in both.runs:
        if run.best.reached:
            np.testing.assert_allclose(run.best.params, [0.3, -0.2, -0.1, 0.4], atol=5e-3)


def test_constrained_optimum_lies_on_the_ellipse(monkeypatch):
    import swabsim.studies.optimize as opt

    # the unconstrained minimum is outside the nostril ellipse: COBYLA must stop on its rim
    monkeypatch.setattr(opt, "evaluate_lines", _bowl(np.array([1.4, 0.0]), np.array([0.0, 0.0])))
    res = optimize(
        force=0.08,
        starts=1,
        max_evaluations=80,
        initial={"start": (0.0, 1e-3, 0.0), "end": tuple(get_anatomy("bent_tube").target_ellipse.center)},
        **FAST,
    )
    best = res.best.best
    assert best.reached
    np.testing.assert_allclose(best.params, [1.0, 0.0, 0.0, 0.0], atol=5e-3)
    # COBYLA's x may end within its constraint tolerance outside the disk (measured 5.4e-5 with
    # scipy 1.17.1); the simulated line is its projection, on or inside the rim
    assert np.hypot(*best.params[:2]) <= 1.0 + 1e-3
    a = get_anatomy("bent_tube")
    assert np.hypot(*a.nostril.coords(np.asarray(best.start))) <= 1.0 + 1e-9
    assert any(not ev.feasible for ev in res.history) or best.feasible


def test_forces_table_and_dask_matches_in_process(dask_client):
    kw = dict(forces=[0.05, 0.12], starts=1, max_evaluations=10, seed=1, **FAST)
    local = optimize(**kw)
    seen: list[Evaluation] = []
    remote = optimize(**kw, client=dask_client, iter_callback=seen.append)
    assert [o.force_N for o in local.optima] == [0.05, 0.12]
    table = local.to_json()["table"]
    assert [r["force_N"] for r in table] == [0.05, 0.12]
    for lo, re_ in zip(local.optima, remote.optima):
        assert re_.best.objective == pytest.approx(lo.best.objective, rel=1e-8)
        assert re_.evaluations == lo.evaluations
    # every remote evaluation reached the callback (through the Dask queue)
    assert sorted((e.run, e.index) for e in seen) == [(e.run, e.index) for e in remote.history]
    js = local.to_json()
    if all(o.best.reached for o in local.optima):
        assert js["energy_range_J"][0] <= js["energy_range_J"][1]
        assert js["average"]["pitch_deg"] == pytest.approx(np.mean([r["pitch_deg"] for r in table]))


def test_optimize_cancellation():
    with pytest.raises(JobCancelled):
        optimize(force=0.08, max_evaluations=10, cancelled=lambda: True, **FAST)


def test_lockstep_on_the_engine_equals_separate_runs():
    import swabsim.studies.optimize as opt

    both = optimize(force=0.08, starts=2, max_evaluations=12, seed=4, **FAST)
    p = OptimizeParams(force=0.08, max_evaluations=12, **FAST)
    for run in both.runs:
        spec = opt._RunSpec(run=run.run, force_N=0.08, start_index=run.start_index, x0=run.x0)
        _, alone = opt._lockstep(p, [spec])
        mine = [ev for ev in both.history if ev.run == run.run]
        assert len(alone) == len(mine)
        # batched and single insertions agree (the engine pads its state product to fixed row blocks)
        np.testing.assert_allclose([ev.objective for ev in alone], [ev.objective for ev in mine], rtol=1e-9)
