"""The phantom's metadata: keys, frame, and consistency with the mesh (S on the nostril, E on the wall)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from swabsim.anatomy.landmarks import ray_last_hit
from swabsim.anatomy.store import shipped_dir

from .conftest import METADATA_KEYS

MM = 1e-3


def _check_ellipse(e):
    n = np.asarray(e["normal"])
    a = np.asarray(e["axes"])
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert a.shape == (2, 3)
    assert np.allclose(a @ a.T, np.eye(2), atol=1e-9)
    assert np.allclose(a @ n, 0.0, atol=1e-9)
    assert all(s > 0 for s in e["semi_axes"])


def test_keys_units_and_hash(phantom, shipped_meta):
    for k in METADATA_KEYS:
        assert k in phantom.metadata, k
    assert phantom.metadata["units"] == "m"
    assert phantom.metadata["side"] == "right"
    assert phantom.metadata["reached"]["tolerance_m"] == 0.002
    assert (
        phantom.metadata["mesh_sha256"]
        == hashlib.sha256((shipped_dir() / "phantom.stl").read_bytes()).hexdigest()
    )
    for k in ("nostril", "target", "other_nostril"):
        _check_ellipse(shipped_meta[k])
    assert phantom.field_kinds == ["grid", "exact"] and phantom.default_field == "grid"


def test_clinical_frame(shipped_meta):
    n = shipped_meta["nostril"]
    assert np.allclose(n["center"], 0.0)  # origin at the nostril centre
    assert np.allclose(n["normal"], [1.0, 0.0, 0.0])  # inserting goes posterior
    assert np.allclose(shipped_meta["palate_plane"]["normal"], [0.0, 0.0, 1.0])  # +x parallel to the palate
    assert np.allclose(shipped_meta["septum_plane"]["normal"], [0.0, 1.0, 0.0])  # from the septum to the side
    assert shipped_meta["septum_plane"]["point"][1] < 0  # right side: the septum (medial) is at -y
    assert shipped_meta["medial_direction"] == [0.0, -1.0, 0.0]
    assert shipped_meta["columella"][1] < 0 < shipped_meta["ala"][1]
    assert shipped_meta["other_nostril"]["center"][1] < shipped_meta["septum_plane"]["point"][1]


def test_S_lies_on_the_nostril(phantom, pure_exact):
    s = phantom.nostril
    rng = np.random.default_rng(3)
    inside = s.sample(rng, 200)
    d, _ = pure_exact.query(inside)
    uv = s.coords(inside)
    # air all over the patch, and the patch fills the opening: its rim is on the tissue surface
    assert (d > -0.02 * MM).all()
    rim = s.point(np.stack([np.cos(t := np.linspace(0, 2 * np.pi, 64, endpoint=False)), np.sin(t)], 1))
    dr, _ = pure_exact.query(rim + np.array([0.05 * MM, 0.0, 0.0]))
    assert np.abs(dr).max() < 0.1 * MM
    assert np.hypot(*uv.T).max() <= 1.0 + 1e-9
    for p in ("columella", "ala"):
        assert np.hypot(*s.coords(np.asarray(phantom.metadata[p])[None])[0]) == pytest.approx(1.0)


def test_E_lies_on_the_posterior_nasopharyngeal_wall(phantom, pure_exact, airway):
    e = phantom.target_ellipse
    rng = np.random.default_rng(4)
    patch = e.sample(rng, 300)
    d, n = pure_exact.query(patch)
    assert np.abs(d).max() < 0.3 * MM  # on the wall
    assert (n @ np.asarray(e.normal) > 0.98).all()  # facing the nostril (the wall curves by < 11 deg)
    hit, _ = ray_last_hit(*airway, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert np.linalg.norm(hit - np.asarray(e.center)) < 0.1 * MM  # straight behind the nostril
    assert e.center[0] > phantom.metadata["dimensions"]["choana_x_m"] + 10 * MM  # behind the choana
    # the reached rule: within 2 mm of the patch, not 3 mm short of it
    target = phantom.target()
    c = np.asarray(e.center)
    assert target.reached((c + 1.5 * MM * np.asarray(e.normal))[None])[0]
    assert not target.reached((c + 3 * MM * np.asarray(e.normal))[None])[0]


def test_palate_and_septum_planes_match_the_mesh(phantom, pure_exact):
    pal = phantom.metadata["palate_plane"]
    # the palate point is on the nasal floor: air just above it, tissue just below
    p = np.asarray(pal["point"])
    assert pure_exact.query((p + [0, 0, 0.3 * MM])[None])[0][0] > 0
    assert pure_exact.query((p - [0, 0, 0.3 * MM])[None])[0][0] < 0
    sep = phantom.metadata["septum_plane"]
    q = np.asarray(sep["point"])
    d, _ = pure_exact.query(q[None])
    assert d[0] < -1.0 * MM  # inside the septum, half its thickness from either wall
    assert d[0] == pytest.approx(-0.5 * phantom.metadata["params"]["septum_thickness"], abs=0.05 * MM)
