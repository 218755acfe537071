"""The model against analytic results (issue 2 acceptance numbers); the same code as `swabsim verify`."""

import numpy as np
import pytest
from swabsim.physics import verify


def _assert_rows(rows):
    for r in rows:
        assert r["passed"], r
        assert np.isfinite(r["model"])


@pytest.mark.parametrize("nodes", [21, 31, 61])
def test_bending_frequencies_within_0p1_percent_and_axial_within_0p5(nodes):
    rows = verify.frequencies(nodes)
    assert len(rows) == 4
    for r in rows[:3]:
        assert r["rel_error"] < 1e-3, r
    assert rows[3]["rel_error"] < 5e-3, rows[3]


def test_frequency_check_detects_a_wrong_model():
    # a deliberately wrong stiffness must fail the same check (the test can fail)
    import scipy.linalg
    from swabsim.physics.beam import BeamModel, SwabParams

    p = SwabParams(nodes=31, youngs_modulus=3.3e9)
    m = BeamModel(p)
    w = np.sqrt(np.sort(scipy.linalg.eigh(m.K_kappa, m.M[1:, 1:], eigvals_only=True)))[0]
    ref = verify.frequencies(31)[0]["analytic"]
    assert abs(w - ref) / ref > 1e-2


def test_static_tip_deflection_within_0p5_percent():
    rows = verify.static_deflection()
    assert rows[0]["rel_error"] < 5e-3
    _assert_rows(rows)


def test_paper_energy_matrix_counts_bending_twice():
    rows = verify.energy_matrix_factor()
    assert rows[0]["model"] == pytest.approx(1.0, rel=1e-12)
    assert rows[1]["model"] == pytest.approx(2.0, rel=1e-12)


@pytest.mark.slow
def test_exponential_integrator_matches_solve_ivp():
    rows = verify.integrator_vs_ivp()
    assert rows[0]["rel_error"] < 1e-8, rows


def test_zero_damping_energy_conserved_over_10000_steps():
    rows = verify.energy_conservation(steps=10_000)
    assert rows[0]["rel_error"] < 1e-9, rows


def test_free_insertion_tends_to_f_over_alpha_x():
    rows = verify.free_insertion(0.08)
    assert rows[0]["analytic"] == pytest.approx(0.1)
    assert rows[0]["rel_error"] < 1e-6


def test_wall_push_comes_to_rest_with_normal_force_f_a():
    rows = verify.wall_push(0.08)
    assert abs(rows[0]["model"] - 1.0) < 1e-2, rows[0]
    assert rows[1]["passed"], rows[1]
    assert rows[2]["model"] < 1e-6 * 0.08, rows[
        2
    ]  # at rest: the force does not oscillate (measured 4.5e-14 N)


def test_stable_over_lambda_and_dt_in_bent_tube():
    rows = verify.stability()
    assert len(rows) == 28  # lambda 1-1e5 N/m (7 values) x dt 0.1, 0.5, 1, 2 ms
    _assert_rows(rows)
    assert max(r["model"] for r in rows) < 1e-2


def test_objective_converges_in_nodes_and_dt():
    rows = verify.convergence()
    for r in rows:
        assert r["rel_error"] < 2e-2, r
        assert r["passed"], r
