"""Perturbation grids: their geometry in the clinical frame, and a small contour run."""

from __future__ import annotations

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.studies.params import PerturbParams
from swabsim.studies.paths import clinical_frame, describe_path
from swabsim.studies.perturb import perturb, perturbation_lines
from swabsim.studies.runner import run_job

from .conftest import CENTER, FAST, simulate_alone

X = np.array([-2.0, -0.5, 0.0, 1.5])
Y = np.array([-1.0, 0.0, 2.5])


@pytest.fixture(scope="module")
def anatomy():
    return get_anatomy("bent_tube")


def _angles(anatomy, S, E):
    d = np.array(
        [
            [describe_path(anatomy, s, e)[k] for s, e in zip(S.reshape(-1, 3), E.reshape(-1, 3))]
            for k in ("pitch_deg", "yaw_deg")
        ]
    )
    return d[0].reshape(S.shape[:2]), d[1].reshape(S.shape[:2])


def test_rotation_about_the_start(anatomy):
    s0, e0 = np.array(CENTER["start"]), np.array(CENTER["end"])
    S, E = perturbation_lines(anatomy, s0, e0, "rotate_start", X, Y)
    assert S.shape == E.shape == (3, 4, 3)
    np.testing.assert_array_equal(S, np.broadcast_to(s0, S.shape))
    p0 = describe_path(anatomy, s0, e0)
    pitch, yaw = _angles(anatomy, S, E)
    np.testing.assert_allclose(pitch - p0["pitch_deg"], np.broadcast_to(Y[:, None], pitch.shape), atol=1e-9)
    np.testing.assert_allclose(yaw - p0["yaw_deg"], np.broadcast_to(X[None, :], yaw.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(E - S, axis=-1), np.linalg.norm(e0 - s0), rtol=1e-12)


def test_rotation_about_the_end_keeps_the_start_on_the_nostril_plane(anatomy):
    s0, e0 = np.array(CENTER["start"]), np.array(CENTER["end"])
    S, E = perturbation_lines(anatomy, s0, e0, "rotate_end", X, Y)
    np.testing.assert_array_equal(E, np.broadcast_to(e0, E.shape))
    n, c = np.asarray(anatomy.nostril.normal), np.asarray(anatomy.nostril.center)
    np.testing.assert_allclose((S - c) @ n, 0.0, atol=1e-12)
    p0 = describe_path(anatomy, s0, e0)
    pitch, yaw = _angles(anatomy, S, E)
    np.testing.assert_allclose(pitch - p0["pitch_deg"], np.broadcast_to(Y[:, None], pitch.shape), atol=1e-9)
    np.testing.assert_allclose(yaw - p0["yaw_deg"], np.broadcast_to(X[None, :], yaw.shape), atol=1e-9)
    # the centre of the grid is the centre line itself
    np.testing.assert_allclose(S[1, 2], s0, atol=1e-12)


def test_translation_is_transverse_and_in_mm(anatomy):
    s0, e0 = np.array([0.0, 1e-3, -5e-4]), np.array(CENTER["end"])
    S, E = perturbation_lines(anatomy, s0, e0, "translate", X, Y)
    d0 = (e0 - s0) / np.linalg.norm(e0 - s0)
    off = S - s0
    np.testing.assert_allclose(E - e0, off, atol=1e-15)  # both ends move together: same direction
    np.testing.assert_allclose(off @ d0, 0.0, atol=1e-15)  # transverse
    XX, YY = np.meshgrid(X, Y)
    np.testing.assert_allclose(np.linalg.norm(off, axis=-1), 1e-3 * np.hypot(XX, YY), rtol=1e-12, atol=1e-18)
    frame = clinical_frame(anatomy)
    assert off[1, 3] @ frame.medial > 0  # +x towards the septum
    assert off[2, 2] @ frame.up > 0  # +y superior


def test_unknown_mode_is_refused(anatomy):
    with pytest.raises(ValueError, match="modes"):
        perturbation_lines(anatomy, CENTER["start"], CENTER["end"], "twist", X, Y)


def test_small_contour_run_matches_direct_simulation():
    res = perturb(
        force=0.08,
        grid=4,
        modes=["rotate_start", "translate"],
        span_deg=2.0,
        span_mm=2.0,
        center=CENTER,
        **FAST,
    )
    assert [g.mode for g in res.grids] == ["rotate_start", "translate"]
    g = res.grids[0]
    assert g.objective.shape == g.reached.shape == (4, 4)
    np.testing.assert_allclose(g.x, np.linspace(-2, 2, 4))
    centre = simulate_alone(PerturbParams(**FAST), CENTER["start"], CENTER["end"])
    assert g.center_reached and centre.reached
    # a line's result does not depend on the batch it ran in
    assert g.center_objective == pytest.approx(centre.objective, rel=1e-9)
    one = simulate_alone(PerturbParams(**FAST), g.starts[3, 0], g.ends[3, 0])
    assert bool(g.reached[3, 0]) == one.reached
    assert g.objective[3, 0] == pytest.approx(one.objective, rel=1e-9)
    js = res.to_json()
    m = js["modes"]["rotate_start"]
    assert m["grid"] == [4, 4] and m["rise_radius"] == 1.0
    assert 0.0 <= m["reached_fraction"] <= 1.0
    assert m["objective_min_reached"] <= m["objective_max_reached"]
    assert js["center"]["pitch_deg"] == pytest.approx(
        describe_path(get_anatomy("bent_tube"), CENTER["start"], CENTER["end"])["pitch_deg"], abs=1e-12
    )


def test_perturb_job_output_has_contours():
    out = run_job("perturb", {"force": 0.08, "grid": 3, "modes": ["rotate_end"], "center": CENTER, **FAST})
    assert set(out.figures) == {"contour_rotate_end"}
    assert out.figures["contour_rotate_end"][:8] == b"\x89PNG\r\n\x1a\n"
    assert out.arrays["rotate_end_objective"].shape == (3, 3)
    assert out.summary["provenance"]["kind"] == "perturb"
