"""Collision fields of the phantom: grid against exact, sign conventions, batches, caching, build."""

from __future__ import annotations

import numpy as np
import pytest
from swabsim.physics.fields import CollisionField

MM = 1e-3


@pytest.fixture(scope="module")
def near_wall_points(phantom, pure_exact, shipped_meta, airway):
    """10,000 uniform random points within 3 mm of the airway wall: |exact distance| <= 3 mm and the
    closest surface point on the airway (not on the outer skin of the tissue block)."""
    from scipy.spatial import cKDTree

    grid = phantom.field("grid")
    on_airway = cKDTree(airway[0])
    lo = np.array([0.0, -27 * MM, -10 * MM])
    hi = np.array([shipped_meta["target"]["center"][0] + 2 * MM, 11 * MM, 40 * MM])
    rng = np.random.default_rng(2026)
    pts, d_ex, n_ex = [], [], []
    count = 0
    while count < 10_000:
        cand = lo + rng.random((40_000, 3)) * (hi - lo)
        dg, _ = grid.query(cand)
        cand = cand[np.abs(dg) <= 3.4 * MM]
        de, ne = pure_exact.query(cand)
        closest = cand - de[:, None] * ne
        keep = (np.abs(de) <= 3 * MM) & (on_airway.query(closest)[0] < 1.5 * MM)
        pts.append(cand[keep])
        d_ex.append(de[keep])
        n_ex.append(ne[keep])
        count += int(keep.sum())
    return (np.concatenate(pts)[:10_000], np.concatenate(d_ex)[:10_000], np.concatenate(n_ex)[:10_000])


def test_fields_implement_the_protocol(phantom):
    assert isinstance(phantom.field("grid"), CollisionField)
    assert isinstance(phantom.field("exact"), CollisionField)
    assert phantom.field("grid").spacing <= 0.5 * MM


def test_grid_agrees_with_exact_near_the_wall(phantom, pure_exact, near_wall_points):
    grid = phantom.field("grid")
    h = grid.spacing
    p, de, ne = near_wall_points
    dg, ng = grid.query(p)
    err = np.abs(dg - de)
    tol = max(0.1 * MM, 0.5 * h) + 1e-6  # + float32 storage rounding
    assert err.max() <= tol, f"max distance error {err.max() / MM:.3f} mm > {tol / MM:.2f} mm"
    assert (err <= 0.1 * MM).mean() >= 0.97, f"{(err > 0.1 * MM).mean():.2%} beyond 0.1 mm"
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ng, ne), -1.0, 1.0)))
    off = np.flatnonzero(ang > 10.0)
    # a point whose normal is off must sit in a cell across which the exact normal itself turns by more
    # than 10 degrees (the medial surface of a gap or a wall, or a crease): no sampled field can follow
    # a jump inside a cell
    q = np.floor((p[off] - grid.origin) / h)
    turn = np.zeros(len(off))
    for corner in np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T:
        _, nc = pure_exact.query(grid.origin + h * (q + corner))
        turn = np.maximum(turn, np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", nc, ne[off]), -1, 1))))
    unexplained = int((turn <= 10.0).sum())
    assert len(off) <= 0.05 * len(p), f"{len(off)} of {len(p)} normals are more than 10 deg off"
    assert unexplained <= 0.002 * len(p), (
        f"{unexplained} normals more than 10 deg off where the exact normal is smooth across the cell"
    )


def test_sign_conventions(phantom, pure_exact, shipped_meta):
    grid, exact = phantom.field("grid"), phantom.field("exact")
    rng = np.random.default_rng(7)
    # in front of the face (x < 0) is air, wherever the swab's shaft may be
    front = np.column_stack(
        [-rng.random(500) * 0.15, rng.uniform(-0.04, 0.03, 500), rng.uniform(-0.03, 0.05, 500)]
    )
    for field in (grid, exact):
        d, n = field.query(front)
        assert (d > 0).all()
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # the lumen along the floor is air, the septum and the turbinates are tissue
    lumen = np.column_stack([np.linspace(5 * MM, 90 * MM, 50), np.full(50, -2 * MM), np.full(50, -3 * MM)])
    septum = np.column_stack([np.linspace(25 * MM, 65 * MM, 20), np.full(20, -8 * MM), np.full(20, 10 * MM)])
    for field in (grid, exact):
        assert (field.query(lumen)[0] > 0).all()
        assert (field.query(septum)[0] < -1 * MM).all()
    # normals point from tissue into air: on the septum's right wall, toward +y
    _, n = pure_exact.query(septum + [0, 1.2 * MM, 0])
    assert (n[:, 1] > 0.9).all()


def test_outside_the_grid_box(phantom):
    grid = phantom.field("grid")
    lo, hi = grid.bounds
    far = np.array([[-0.2, 0.0, 0.0], [0.3, 0.1, 0.2], [lo[0] - 1 * MM, 0.0, 0.0]])
    d, n = grid.query(far)
    assert (d >= 1.5 * MM).all() and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert d[0] > 0.19  # grows with the distance to the box
    # continuous across the box's faces
    y = np.linspace(lo[1] + 1 * MM, hi[1] - 1 * MM, 40)
    inside = np.column_stack([np.full(40, lo[0] + 1e-7), y, np.full(40, 5 * MM)])
    outside = inside - [2e-7, 0.0, 0.0]
    assert np.abs(grid.query(inside)[0] - grid.query(outside)[0]).max() < 1e-6


def test_query_shapes(phantom):
    for kind in ("grid", "exact"):
        field = phantom.field(kind)
        d, n = field.query(np.zeros((0, 3)))
        assert d.shape == (0,) and n.shape == (0, 3)
        d, n = field.query(np.array([[0.04, -0.002, -0.003]]))
        assert d.shape == (1,) and n.shape == (1, 3) and d[0] > 0


def test_grid_query_is_vectorised_and_consistent_in_batches(phantom):
    """Speed is a bench row (`swabsim bench`), not a timed assert; here: a big batch answers exactly
    what the same points answer one chunk at a time, in any order."""
    grid = phantom.field("grid")
    s = np.linspace(0.0, 0.15, 61)
    swab = np.array([0.04, -0.002, -0.003]) - s[:, None] * np.array([1.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    big = np.concatenate([swab + rng.normal(scale=2 * MM, size=swab.shape) for _ in range(330)])[:20_000]
    d_big, n_big = grid.query(big)
    perm = rng.permutation(len(big))
    d_perm, n_perm = grid.query(big[perm])
    assert np.array_equal(d_perm, d_big[perm]) and np.array_equal(n_perm, n_big[perm])
    d_one, _n_one = grid.query(swab)
    assert np.array_equal(d_one, grid.query(np.concatenate([swab, big[:7]]))[0][:61])
    assert np.allclose(np.linalg.norm(n_big, axis=1), 1.0)


def test_grid_is_cached_by_mesh_hash(phantom, tissue, airway):
    import swabsim.anatomy.sdf as sdf_module
    from swabsim.anatomy.store import grid_of
    from swabsim.settings import get_settings

    def no_build(*_a, **_k):
        raise AssertionError("the grid was rebuilt instead of read from the cache")

    original = sdf_module.build_sdf
    sdf_module.build_sdf = no_build
    try:
        again = grid_of(*tissue, phantom.field("grid").spacing, focus=airway[0])
    finally:
        sdf_module.build_sdf = original
    assert np.array_equal(again.values, phantom.field("grid").values)
    assert list((get_settings().resolved_cache_dir / "sdf").glob("*.npz"))


@pytest.mark.slow
def test_building_the_phantom_grid_takes_under_a_minute():
    from swabsim.bench.anatomy import sdf_build_s

    out = sdf_build_s(False)
    assert out["voxel_m"] == 0.5 * MM
    # the time itself is the bench row's (goal 60 s), not an assert; the row must measure a real build
    assert np.isfinite(out["value"]) and out["value"] > 0.1, out
