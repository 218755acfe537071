"""Mucosa maps (swabsim.anatomy.mucosa): regions, the tissue-depth cap, the grid table's columns, and
that the paper law does not see them."""

from __future__ import annotations

import numpy as np
import pytest
from swabsim.anatomy import mucosa
from swabsim.anatomy.sdf import GridField

MM = 1e-3


def _slab_field(thickness: float, centre: float = 0.37 * MM, h: float = 0.5 * MM):
    """A wall of tissue |y - centre| < thickness / 2 (a septum), air on both sides; exact distances."""
    xs = np.arange(0.0, 40 * MM + h / 2, h)
    ys = np.arange(-(thickness / 2 + 3 * MM), thickness / 2 + 3 * MM + h / 2, h) + 0.1234 * h
    zs = np.arange(-5 * MM, 5 * MM + h / 2, h)
    _, Y, _ = np.meshgrid(xs, ys, zs, indexing="ij")
    values = np.abs(Y - centre) - thickness / 2
    normals = np.zeros((*values.shape, 3))
    normals[..., 1] = np.where(Y >= centre, 1.0, -1.0)
    origin = np.array([xs[0], ys[0], zs[0]])
    return GridField(values, origin, h, normals.astype(np.float32))


def _slab_meta(centre: float = 0.37 * MM) -> dict:
    return {
        "palate_plane": {"point": [0.0, 0.0, -30 * MM], "normal": [0.0, 0.0, 1.0]},
        "septum_plane": {"point": [20 * MM, centre, 0.0], "normal": [0.0, 1.0, 0.0]},
        "target": {"center": [60 * MM, 0.0, 0.0]},
        "nostril": {"center": [0.0, 0.0, 0.0]},
        "dimensions": {"valve_x_m": 5 * MM, "choana_x_m": 50 * MM},
    }


@pytest.mark.parametrize("thickness", [2e-3, 3e-3, 5.3e-3, 8e-3])
def test_tissue_depth_is_half_the_slab(thickness):
    """The depth to the medial axis along -n, on a slab of known thickness: T / 2 within half a voxel."""
    f = _slab_field(thickness)
    c = 0.37 * MM
    rng = np.random.default_rng(1)
    n = 200
    x = rng.uniform(5 * MM, 35 * MM, n)
    z = rng.uniform(-4 * MM, 4 * MM, n)
    side = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    pts = np.stack([x, c + side * thickness / 2, z], axis=1)
    nrm = np.stack([np.zeros(n), side, np.zeros(n)], axis=1)
    depth = mucosa.tissue_depth(f, pts, nrm, max_depth=20 * MM)
    assert np.abs(depth - thickness / 2).max() <= 0.5 * f.spacing  # measured: <= 0.13 mm
    # oblique rays see a longer chord to the mid-plane: T / (2 cos a)
    a = np.deg2rad(40.0)
    obl = np.stack([np.full(n, np.sin(a)), side * np.cos(a), np.zeros(n)], axis=1)
    depth_obl = mucosa.tissue_depth(f, pts, obl, max_depth=20 * MM)
    assert np.abs(depth_obl - thickness / (2 * np.cos(a))).max() <= 0.5 * f.spacing / np.cos(a)
    # capped march: a thick wall reports the cap depth
    assert np.allclose(mucosa.tissue_depth(f, pts[:5], nrm[:5], max_depth=0.6 * MM), 0.6 * MM)


@pytest.mark.parametrize("thickness", [2e-3, 3e-3, 8e-3, 16e-3])
def test_cap_on_a_septum_of_known_thickness(thickness):
    """h = min(region value, CAP_FRACTION x T/2) on both faces of a septum; the layer plus an equal
    support compression never reaches the mid-plane."""
    f = _slab_field(thickness)
    meta = _slab_meta()
    arrays = mucosa.compute_map(f, meta)
    f.set_tissue(arrays["thickness"], np.full(f.shape, arrays["modulus_uniform"][0], np.float32))
    septum = mucosa.REGIONS["septum"][0]
    expected = min(septum, mucosa.CAP_FRACTION * thickness / 2)
    c = 0.37 * MM
    for side in (1.0, -1.0):
        for dy in (0.0, 0.4 * MM):  # on the surface and 0.4 mm into the air (where swab centres are)
            y = c + side * (thickness / 2 + dy)
            pts = np.array([[x, y, z] for x in (15 * MM, 20 * MM, 30 * MM) for z in (-2 * MM, 0.0, 2 * MM)])
            h, e = f.query_tissue(pts)
            assert np.allclose(h, expected, rtol=0, atol=0.5 * mucosa.CAP_FRACTION * f.spacing)
            assert np.all(2 * h <= thickness / 2 + 0.5 * f.spacing)  # layer + support: short of the middle
            assert np.allclose(e, 250e3)
    s = mucosa.summary(arrays)
    assert set(s["regions"]) >= {"septum"}
    binds = s["regions"]["septum"]["cap_binds_fraction"]
    assert binds > 0.95 if expected < septum - 0.2 * MM else binds < 0.05


def test_grid_table_columns_and_kernel_spec():
    f = _slab_field(3e-3)
    kind, par, table = f.kernel_spec()
    assert table.shape == (np.prod(f.shape), 4) and table.dtype == np.float32 and not f.has_tissue
    dist0 = f.query(np.array([[10 * MM, 2 * MM, 0.0]]))[0]
    # without a map: the mucosa law's defaults
    h, e = f.query_tissue(np.zeros((3, 3)))
    assert np.all(h == 1e-3) and np.all(e == 250e3)
    rng = np.random.default_rng(0)
    th = rng.uniform(0.2e-3, 4e-3, f.shape).astype(np.float32)
    mo = rng.uniform(1e5, 1e6, f.shape).astype(np.float32)
    f.set_tissue(th, mo)
    kind2, par2, table2 = f.kernel_spec()
    assert kind2 == kind and np.array_equal(par2, par)
    assert table2.shape == (np.prod(f.shape), 6) and table2.dtype == np.float32
    assert table2.flags.c_contiguous
    assert np.array_equal(table2[:, :4], table)  # distance and normal columns unchanged
    assert np.array_equal(table2[:, 4], th.ravel()) and np.array_equal(table2[:, 5], mo.ravel())
    assert f.query(np.array([[10 * MM, 2 * MM, 0.0]]))[0] == dist0
    with pytest.raises(ValueError, match="thickness"):
        f.set_tissue(th[:-1], mo[:-1])
    with pytest.raises(ValueError, match="modulus"):
        f.set_tissue(th, -mo)


def test_columns_interpolate_like_the_distance():
    """query_tissue is the same trilinear interpolation as the distance: a column holding the distance
    (shifted positive) interpolates to the distance; the engine's compiled kernel, fed the tissue
    column in place of the distance, gives query_tissue's values."""
    from swabsim.physics._kernels import grid_query

    f = _slab_field(3e-3)
    shift = 0.02
    th = (f.values.astype(np.float64) + shift).astype(np.float32)
    mo = (f.values.astype(np.float64) * 1e7 + 5e5).astype(np.float32)
    f.set_tissue(th, mo)
    rng = np.random.default_rng(2)
    lo, hi = f.bounds
    pts = rng.uniform(lo, hi, (5000, 3))
    d, _ = f.query(pts)
    h, e = f.query_tissue(pts)
    assert np.allclose(h - shift, d, rtol=0, atol=1e-8)
    assert np.allclose((e - 5e5) / 1e7, d, rtol=0, atol=1e-6)
    # the compiled kernel on the tissue columns
    _, ny, nz = f.shape
    for col, ref in ((4, h), (5, e)):
        tab = np.ascontiguousarray(f._table[:, [col, 1, 2, 3]])
        out, nrm = np.empty(len(pts)), np.empty((len(pts), 3))
        grid_query(pts, tab, f._origin_scaled, f._inv_h, f._qmax, ny, nz, f.spacing, out, nrm)
        assert np.allclose(out, ref, rtol=1e-12, atol=0)
    # outside the box: the clamped point's values (the distance grows there, the tissue does not)
    out_pts = np.array([[hi[0] + 5 * MM, 0.0, 0.0], [lo[0] - 1 * MM, lo[1] - 2 * MM, 0.0]])
    clamped = np.clip(out_pts, lo, hi)
    assert np.allclose(f.query_tissue(out_pts)[0], f.query_tissue(clamped)[0], rtol=0, atol=1e-12)


def test_deterministic_regeneration():
    f1, f2 = _slab_field(3e-3), _slab_field(3e-3)
    a = mucosa.compute_map(f1, _slab_meta())
    b = mucosa.compute_map(f2, _slab_meta())
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_region_overrides_and_bad_overrides():
    meta = dict(_slab_meta(), mucosa={"regions": {"septum": {"thickness_m": 0.5e-3, "modulus_pa": 1e6}}})
    th, mo = mucosa.region_values(meta)
    i = mucosa.REGION_NAMES.index("septum")
    assert th[i] == 0.5e-3 and mo[i] == 1e6
    f = _slab_field(8e-3)
    arrays = mucosa.compute_map(f, meta)
    assert "modulus" in arrays  # no longer uniform
    f.set_tissue(arrays["thickness"], arrays["modulus"])
    h, e = f.query_tissue(np.array([[20 * MM, 0.37 * MM + 4.2 * MM, 0.0]]))
    assert h[0] == pytest.approx(0.5e-3, abs=1e-6) and e[0] == pytest.approx(1e6, rel=1e-6)
    # a built phantom's swollen turbinates carry the swelling as mucosa (times the phantom's scale)
    th, _ = mucosa.region_values({"params": {"turbinate_swelling": 1e-3, "scale": 1.2}})
    assert th[mucosa.REGION_NAMES.index("turbinates")] == pytest.approx(2e-3 + 1.2e-3)
    assert th[mucosa.REGION_NAMES.index("septum")] == pytest.approx(3.5e-3)
    with pytest.raises(ValueError, match="mucosa.regions: unknown region 'nose'"):
        mucosa.region_values({"mucosa": {"regions": {"nose": {"thickness_m": 1e-3}}}})
    with pytest.raises(ValueError, match=r"mucosa.regions.floor.thickness_m: must be in"):
        mucosa.region_values({"mucosa": {"regions": {"floor": {"thickness_m": -1.0}}}})


def test_analytic_fields_carry_uniform_values():
    from swabsim.anatomy import get_anatomy

    for name in ("halfspace", "bent_tube", "narrow_tube"):
        a = get_anatomy(name)
        f = a.field()
        assert f.mucosa_thickness == 1e-3 and f.mucosa_modulus == 250e3
        h, e = f.query_tissue(np.zeros((4, 3)))
        assert np.all(h == 1e-3) and np.all(e == 250e3)
        assert a.mucosa_summary()["uniform"] is True


# ----------------------------------------------------------------------------------------------
# the phantom


@pytest.fixture(scope="module")
def phantom_grid(phantom):
    return phantom.field("grid")


def _surface_probe(f, point, direction, depth=0.5 * MM):
    """The first surface point along a ray from ``point`` (in air) toward ``direction``, and the
    point ``depth`` back from it in the air."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    s = np.arange(0.0, 30 * MM, 0.05 * MM)
    pts = np.asarray(point, float) + s[:, None] * direction
    d, _ = f.query(pts)
    k = int(np.argmax(d <= 0.0))
    assert d[0] > 0 and k > 0
    return pts[k], pts[k] - depth * direction


def test_phantom_regions(phantom, phantom_grid):
    """Known surfaces of the phantom land in their regions, with the region's value or its cap (the
    blend along the surface moves a value by at most 0.05 mm this far from a region boundary)."""
    f = phantom_grid
    assert f.has_tissue and f.kernel_spec()[2].shape[1] == 6
    meta = phantom.metadata
    dims = meta["dimensions"]
    zf, ys = dims["floor_z_m"], dims["septum_y_m"]
    depths = mucosa.landmark_depths(f, meta)
    assert depths["valve_x_source"] == "generator" and depths["valve_x_m"] == pytest.approx(17 * MM)
    cases = {
        # name: (start in air, direction toward the wall)
        "floor": ([45 * MM, ys + 4 * MM, zf + 3 * MM], [0, 0, -1]),
        "septum": ([45 * MM, ys + 1.2 * MM, zf + 30 * MM], [0, -1, 0]),
        "turbinates": ([45 * MM, ys + 1.2 * MM, zf + 14 * MM], [0, 1, 0]),  # inferior turbinate, medial face
        "valve": ([17 * MM, ys + 2 * MM, zf + 4 * MM], [0, 1, 0]),
        "nasopharynx": ([85 * MM, 0.0, 0.0], [1, 0, 0]),
    }
    for name, (start, direction) in cases.items():
        q, air = _surface_probe(f, start, direction)
        _, nrm = f.query(q[None])
        t = mucosa.tissue_depth(f, q[None], nrm, 10 * MM)
        code = mucosa.classify(q[None], nrm, meta, depths, medial_depth=t)[0]
        assert mucosa.REGION_NAMES[code] == name, (name, q)
        h, e = f.query_tissue(air[None])
        nominal = mucosa.REGIONS[name][0]
        assert e[0] == pytest.approx(250e3)
        assert h[0] <= nominal + 0.05 * MM and h[0] <= mucosa.CAP_FRACTION * t[0] + 0.3 * MM
    # the 3 mm septum: half-thickness 1.5 mm, so the cap binds at 0.75 mm
    _, air = _surface_probe(f, [45 * MM, ys + 1.2 * MM, zf + 30 * MM], [0, -1, 0])
    assert f.query_tissue(air[None])[0][0] == pytest.approx(0.75 * MM, abs=0.15 * MM)
    # the floor: under 0.5 mm; the turbinates: 1-3 mm
    _, air = _surface_probe(f, [45 * MM, ys + 4 * MM, zf + 3 * MM], [0, 0, -1])
    assert f.query_tissue(air[None])[0][0] < 0.5 * MM
    s = phantom.mucosa_summary()
    assert s["regions"]["septum"]["cap_binds_fraction"] > 0.9
    assert s["regions"]["floor"]["thickness_median_mm"] < 0.5
    assert 1.0 <= s["regions"]["turbinates"]["thickness_median_mm"] <= 3.0


def test_phantom_map_regenerates_bitwise(phantom, phantom_grid):
    """The stored (cached) map equals a fresh computation, node for node."""
    from swabsim.anatomy.store import read_stl

    fresh = GridField(
        phantom_grid.values,
        phantom_grid.origin,
        phantom_grid.spacing,
        phantom_grid._table[:, 1:4].reshape(*phantom_grid.shape, 3),
    )
    arrays = mucosa.compute_map(fresh, phantom.metadata, focus=read_stl(phantom.mesh_path)[0])
    assert np.array_equal(arrays["thickness"], phantom_grid.thickness)
    assert np.all(phantom_grid.modulus == np.float32(arrays["modulus_uniform"][0]))


def test_paper_law_ignores_the_map(phantom, phantom_grid):
    """The same phantom insertions with and without the map's columns: bitwise the same results."""
    from swabsim.physics.simulate import simulate_batch

    g = phantom_grid
    bare = GridField(g.values, g.origin, g.spacing, g._table[:, 1:4].reshape(*g.shape, 3))
    assert bare.kernel_spec()[2].shape[1] == 4 and g.kernel_spec()[2].shape[1] == 6
    tgt = np.asarray(phantom.target_ellipse.center)
    starts = np.array([[0.0, 0.0, 0.0], [0.0, -2 * MM, -3 * MM], [0.0, 1 * MM, 2 * MM]])
    ends = np.array([tgt, [95 * MM, -2 * MM, -3 * MM], tgt + [0.0, 2 * MM, 6 * MM]])
    forces = np.array([0.08, 0.3, 0.6])
    kw = {"target": phantom.target(), "time_limit": 1.5}
    a = simulate_batch(starts, ends, forces, field=g, **kw)
    b = simulate_batch(starts, ends, forces, field=bare, **kw)
    for i in range(len(forces)):
        ra, rb = a.row(i), b.row(i)
        ra.pop("wall_time_s", None), rb.pop("wall_time_s", None)
        assert ra == rb
    assert sum(a.row(i)["contact_steps"] for i in range(3)) > 0  # the runs do touch the walls


def test_valve_and_choana_estimated_from_the_grid(phantom, phantom_grid):
    """Without the generator's dimensions, the grid estimate finds the phantom's valve (17 mm) and
    choana (72 mm); an override in metadata['mucosa'] wins over both."""
    meta = {k: v for k, v in phantom.metadata.items() if k != "dimensions"}
    est = mucosa.landmark_depths(phantom_grid, meta)
    assert est["valve_x_source"] == est["choana_x_source"] == "grid"
    assert est["valve_x_m"] == pytest.approx(17 * MM, abs=1 * MM)  # measured 17.0
    assert est["choana_x_m"] == pytest.approx(72 * MM, abs=1.5 * MM)  # measured 71.5
    over = mucosa.landmark_depths(phantom_grid, dict(meta, mucosa={"valve_x_m": 0.02, "choana_x_m": 0.06}))
    assert over == {
        "valve_x_m": 0.02,
        "valve_x_source": "override",
        "choana_x_m": 0.06,
        "choana_x_source": "override",
    }


def test_anatomy_show_reports_the_map(capsys, phantom):
    import json

    from swabsim.cli import main

    assert main(["anatomy", "show", "phantom", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["mucosa_map"]
    assert s["cap_fraction"] == mucosa.CAP_FRACTION and s["valve_x_source"] == "generator"
    for region in ("septum", "valve", "floor", "turbinates", "nasopharynx"):
        r = s["regions"][region]
        assert r["thickness_min_mm"] <= r["thickness_median_mm"] <= r["thickness_max_mm"]
        assert r["modulus_pa"] == 250e3
    assert main(["anatomy", "show", "bent_tube", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["mucosa_map"]
    assert s["uniform"] is True and s["thickness_m"] == 1e-3 and s["modulus_pa"] == 250e3


def test_a_failed_map_leaves_the_field_usable_and_bad_overrides_refuse(monkeypatch, phantom):
    """A map that cannot be computed (an unexpected error) leaves the paper law's field as it was,
    with the reason in the summary; bad overrides in the metadata refuse with the key's name."""
    from pathlib import Path

    from swabsim.anatomy.store import anatomy_from_files

    def broken(*args, **kwargs):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(mucosa, "attach", broken)
    a = anatomy_from_files(dict(phantom.metadata), Path(phantom.mesh_path))
    g = a.field("grid")
    assert not g.has_tissue and g.kernel_spec()[2].shape[1] == 4
    assert "simulated failure" in a.mucosa_summary()["error"]
    monkeypatch.undo()
    bad = dict(phantom.metadata, mucosa={"regions": {"floor": {"modulus_pa": 0.0}}})
    with pytest.raises(ValueError, match=r"mucosa.regions.floor.modulus_pa: must be in"):
        anatomy_from_files(bad, Path(phantom.mesh_path)).field("grid")
