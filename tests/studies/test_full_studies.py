"""Full-size studies on the default phantom, checked against the paper's qualitative findings.

Marked ``benchmark``: excluded from the suite (minutes on 2 cores); run with
``pytest tests/studies -m benchmark``. Their timings are ``swabsim bench`` rows."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.benchmark


@pytest.fixture(scope="module")
def phantom():
    from swabsim.anatomy import list_anatomies

    assert "phantom" in list_anatomies()  # shipped in meshes/
    return "phantom"


def test_sweep_success_rises_and_plateaus(phantom, dask_client):
    from swabsim.studies.sweep import sweep

    res = sweep(anatomy=phantom, samples=4000, seed=0, client=dask_client)
    rates = np.array([b.success_rate for b in res.bins])
    assert rates[-3:].mean() > rates[0]  # more force, more success
    assert res.plateau["force_at_90pct_plateau_N"] is not None
    medians = np.array([b.contact_force_quartiles_N[1] for b in res.bins])
    assert np.corrcoef(np.arange(len(medians)), medians)[0, 1] > 0.5  # response forces grow with f_a


def test_optimum_energy_and_pitch(phantom, dask_client):
    from swabsim.studies.optimize import optimize

    res = optimize(anatomy=phantom, force=0.08, starts=4, seed=0, client=dask_client)
    best = res.best
    assert best.best.reached
    assert 1e-7 < best.best.objective < 1e-2
    assert abs(best.clinical["pitch_deg"]) < 10.0


def test_objective_rises_away_from_the_optimum(phantom, dask_client):
    from swabsim.studies.optimize import optimize
    from swabsim.studies.perturb import perturb

    opt = optimize(anatomy=phantom, force=0.08, starts=4, seed=0, client=dask_client)
    center = {"start": opt.best.best.start, "end": opt.best.best.end}
    res = perturb(anatomy=phantom, force=0.08, grid=40, center=center, client=dask_client)
    for g in res.grids:
        s = g.summary()
        assert s["center_reached"]
        # within 1 deg / 2 mm the objective rises by at least 3x or some lines stop reaching
        assert (s["max_log10_rise_within_radius"] or 0) > 0.5 or s["unreached_fraction_within_radius"] > 0
