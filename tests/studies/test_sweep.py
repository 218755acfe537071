"""Force sweep: the binomial interval, the plateau fit, binning, and a small sweep on the bent tube."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats as st
from swabsim.studies.runner import JobCancelled
from swabsim.studies.sweep import bin_sweep, plateau_force, sample_lines, sweep, wilson_interval

from .conftest import FAST, SWEEP_BIN_KEYS


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (57, 400), (1, 1), (399, 400)])
def test_wilson_interval_matches_scipy(k, n):
    lo, hi = wilson_interval(k, n)
    ref = st.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert float(lo) == pytest.approx(ref.low, abs=1e-12)
    assert float(hi) == pytest.approx(ref.high, abs=1e-12)


def test_wilson_interval_vectorised_and_empty_bin():
    lo, hi = wilson_interval(np.array([0, 5, 0]), np.array([0, 10, 4]))
    assert lo.tolist()[0] == 0.0 and hi.tolist()[0] == 1.0  # no data: the whole range
    assert lo[1] < 0.5 < hi[1]
    assert lo[2] == 0.0 and 0.0 < hi[2] < 1.0


def test_plateau_force_on_a_known_curve():
    # P(success) = 0.8 min(f / 0.05, 1): plateau 0.8, 90 % of it at f = 0.045
    rng = np.random.default_rng(1)
    f = rng.uniform(0.001, 0.2, 20000)
    y = rng.random(20000) < 0.8 * np.minimum(f / 0.05, 1.0)
    out = plateau_force(f, y)
    assert out["plateau_success_rate"] == pytest.approx(0.8, abs=0.02)
    assert out["force_at_90pct_plateau_N"] == pytest.approx(0.045, abs=0.004)
    assert np.all(np.diff(out["fit_success"]) >= -1e-12)  # the fit is non-decreasing


def test_plateau_force_without_success():
    out = plateau_force([0.01, 0.02, 0.03, 0.04], [False] * 4)
    assert out["plateau_success_rate"] == 0.0
    assert out["force_at_90pct_plateau_N"] is None


def test_bin_sweep_counts_and_quartiles():
    f = np.array([0.01, 0.02, 0.06, 0.07, 0.08, 0.1])
    reached = np.array([False, True, True, True, False, True])
    contact = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    bins = bin_sweep(f, reached, contact, contact * 1e-5, np.array([0.0, 0.05, 0.1]))
    assert [b.n for b in bins] == [2, 4]  # 0.1 falls in the last (closed) bin
    assert [b.successes for b in bins] == [1, 3]
    assert bins[1].success_rate == pytest.approx(0.75)
    assert bins[1].contact_force_quartiles_N == pytest.approx(
        np.percentile([0.3, 0.4, 0.5, 0.6], [25, 50, 75])
    )
    assert bins[1].contact_force_whiskers_N == pytest.approx([0.3, 0.6])
    assert bins[1].contact_force_quartiles_reached_N == pytest.approx(
        np.percentile([0.3, 0.4, 0.6], [25, 50, 75])
    )


def test_samples_are_uniform_in_the_ellipses_and_seeded():
    from swabsim.anatomy import get_anatomy

    a = get_anatomy("bent_tube")
    s1, e1, f1 = sample_lines(a, 2000, 0.001, 0.2, seed=3)
    s2, e2, f2 = sample_lines(a, 2000, 0.001, 0.2, seed=3)
    assert np.array_equal(s1, s2) and np.array_equal(e1, e2) and np.array_equal(f1, f2)
    assert a.nostril.contains(s1).all() and a.target_ellipse.contains(e1).all()
    # area-uniform: the fraction inside half the radius is 1/4 (binomial sd ~0.01)
    r = np.hypot(*a.nostril.coords(s1).T)
    assert np.mean(r < 0.5) == pytest.approx(0.25, abs=0.035)
    assert f1.min() >= 0.001 and f1.max() <= 0.2


@pytest.fixture(scope="module")
def small_sweep():
    return sweep(samples=64, bins=4, seed=5, **FAST)


def test_small_sweep_on_bent_tube(small_sweep):
    res = small_sweep
    js = res.to_json()
    assert sum(b["n"] for b in js["bins"]) == 64
    assert sum(b["successes"] for b in js["bins"]) == int(res.lines["reached"].sum())
    for b in js["bins"]:
        assert b["ci_low"] - 1e-12 <= b["success_rate"] <= b["ci_high"] + 1e-12
        assert set(b) >= SWEEP_BIN_KEYS
    # in 1.5 s, weak pushes do not get through the bend, strong ones do
    assert js["bins"][0]["success_rate"] <= 0.5
    assert js["bins"][-1]["success_rate"] >= 0.9
    f90 = js["force_at_90pct_plateau_N"]
    assert f90 is not None and 0.001 < f90 < 0.1
    # the reaching insertions' arrays are consistent with the engine's penalty
    ok = res.lines["reached"]
    assert np.all(res.lines["objective"][~ok] == 1000.0)
    assert np.all(res.lines["objective"][ok] == res.lines["mean_strain_energy_J"][ok])
    # escapes are counted per line and per bin (none in the bent tube at <= 0.2 N with the paper law)
    assert js["escaped"] == int(res.lines["escaped"].sum()) == sum(js["escaped_by_bin"]) == 0
    assert len(js["escaped_by_bin"]) == len(js["bins"])
    assert 0.0 < js["max_compression_mm"] == res.lines["max_compression_mm"].max() < 0.5
    # starts on the nostril disk's rim leave the 1 mm tip partly in the wall: counted, at most r deep
    ov = res.lines["start_overlap_mm"]
    assert js["starts_overlapping"] == int(np.sum(ov > 0)) and np.all((ov >= 0) & (ov < 1.0))


def test_sweep_is_independent_of_chunking(small_sweep):
    other = sweep(samples=64, bins=4, seed=5, chunk=16, **FAST)
    assert np.array_equal(other.lines["reached"], small_sweep.lines["reached"])
    np.testing.assert_allclose(other.lines["objective"], small_sweep.lines["objective"], rtol=1e-9, atol=0)


def test_sweep_on_dask_matches_in_process(small_sweep, dask_client):
    other = sweep(samples=64, bins=4, seed=5, chunk=16, client=dask_client, **FAST)
    assert np.array_equal(other.lines["reached"], small_sweep.lines["reached"])
    np.testing.assert_allclose(other.lines["objective"], small_sweep.lines["objective"], rtol=1e-9, atol=0)
    np.testing.assert_allclose(
        other.lines["mean_contact_force_N"], small_sweep.lines["mean_contact_force_N"], rtol=1e-9, atol=1e-15
    )


def test_sweep_cancellation_in_process_and_on_dask(dask_client):
    with pytest.raises(JobCancelled):
        sweep(samples=8, cancelled=lambda: True, **FAST)
    calls = {"n": 0}

    def later():  # cancel once the first chunk has been submitted
        calls["n"] += 1
        return calls["n"] > 1

    with pytest.raises(JobCancelled):
        sweep(samples=64, chunk=8, client=dask_client, cancelled=later, **FAST)


def _job_on_a_worker(params):
    # what the service's worker does: the job is a Dask task and fans out through worker_client()
    from distributed import worker_client
    from swabsim.studies.runner import run_job

    with worker_client(separate_thread=True) as client:
        out = run_job("sweep", params, client=client)
    return out.summary


def test_sweep_job_running_as_a_dask_task(dask_client, small_sweep):
    params = {"samples": 64, "bins": 4, "seed": 5, **FAST}
    summary = dask_client.submit(_job_on_a_worker, params, pure=False).result(timeout=300)
    assert [b["successes"] for b in summary["bins"]] == [b.successes for b in small_sweep.bins]
    assert summary["provenance"]["seed"] == 5


def test_clear_starts_redraws_only_the_starts_in_the_wall():
    """clear_starts: no sampled start leaves the tip inside tissue; the ends, the forces and the starts
    that were clear are the plain sample's; the choice is recorded with the sweep's parameters."""
    from swabsim.anatomy import get_anatomy
    from swabsim.studies.sweep import sample_lines, sweep

    a = get_anatomy("phantom")
    plain = sweep(anatomy="phantom", samples=24, seed=3, time_limit=0.02)
    clear = sweep(anatomy="phantom", samples=24, seed=3, time_limit=0.02, clear_starts=True)
    assert plain.to_json()["starts_overlapping"] > 0
    assert clear.to_json()["starts_overlapping"] == 0
    assert np.all(clear.lines["start_overlap_mm"] == 0.0)
    s0, e0, f0 = sample_lines(a, 24, 0.001, 0.2, 3)
    kept = plain.lines["start_overlap_mm"] == 0.0
    assert np.array_equal(clear.lines["starts"][kept], s0[kept])
    assert not np.any(np.all(clear.lines["starts"][~kept] == s0[~kept], axis=1))
    assert np.array_equal(clear.lines["ends"], e0) and np.array_equal(clear.lines["forces"], f0)
    assert clear.params.clear_starts is True


def test_stall_time_ends_stalled_lines_and_keeps_the_outcomes():
    """sweep(stall_time=1): the lines it ends are counted in the summary (``stalled``) and flagged per
    line (``stopped_stalled_s``); every line's reached flag and objective are the default sweep's, and
    the setting is recorded with the parameters."""
    from swabsim.studies.sweep import sweep

    plain = sweep(anatomy="phantom", samples=48, seed=0, time_limit=3.0)
    stall = sweep(anatomy="phantom", samples=48, seed=0, time_limit=3.0, stall_time=1.0)
    assert plain.to_json()["stalled"] == 0 and np.isnan(plain.lines["stopped_stalled_s"]).all()
    n = stall.to_json()["stalled"]
    assert n >= 3 and n == int(np.isfinite(stall.lines["stopped_stalled_s"]).sum())
    assert np.array_equal(stall.lines["reached"], plain.lines["reached"])
    assert np.array_equal(stall.lines["objective"], plain.lines["objective"])
    assert stall.to_json()["success_rate"] == plain.to_json()["success_rate"]
    assert stall.params.stall_time == 1.0
