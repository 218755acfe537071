"""The shipped narrow phantom (``phantom_narrow``): the default phantom with the inferior turbinate 1 mm
above the floor. Regeneration, the one changed parameter, and the geometric facts that make it
paper-like: no straight line from the nostril ellipse to the target ellipse clears a 1 mm swab, while
a curved route (the channel between the turbinate and the septum, along the floor) holds it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from swabsim.anatomy.phantom import SHIPPED_VARIANTS, PhantomParams, generate_shipped, metadata_json
from swabsim.anatomy.store import read_stl, shipped_dir

from .conftest import air_intervals_on_line, with_fields

MM = 1e-3
P = PhantomParams()
ZF = -0.45 * P.nostril_height
YMID = -0.5 * P.nostril_width - 0.5 * P.columella_width


@pytest.fixture(scope="module")
def narrow():
    return with_fields("phantom_narrow")


@pytest.fixture(scope="module")
def narrow_mesh():
    return read_stl(shipped_dir() / "phantom_narrow.stl")


def test_regenerating_gives_the_shipped_files():
    folder = shipped_dir()
    ph = generate_shipped("phantom_narrow")
    assert ph.stl == (folder / "phantom_narrow.stl").read_bytes()
    assert metadata_json(ph.metadata) == (folder / "phantom_narrow.json").read_text()
    # the default phantom is the variant without changes
    assert generate_shipped("phantom").stl == (folder / "phantom.stl").read_bytes()
    with pytest.raises(ValueError, match="name"):
        generate_shipped("nope")


def test_only_the_turbinate_floor_gap_differs():
    base = json.loads((shipped_dir() / "phantom.json").read_text())
    meta = json.loads((shipped_dir() / "phantom_narrow.json").read_text())
    changed = {k for k in base["params"] if base["params"][k] != meta["params"][k]}
    assert changed == {"inferior_turbinate_floor_gap"} == set(SHIPPED_VARIANTS["phantom_narrow"][0])
    assert meta["params"]["inferior_turbinate_floor_gap"] == 1 * MM
    assert meta["dimensions"]["inferior_turbinate_lower_edge_m"] == 1 * MM
    assert meta["name"] == "phantom_narrow" and "phantom_narrow" in meta["provenance"]
    for key in ("nostril", "other_nostril", "target", "palate_plane", "septum_plane", "columella", "ala"):
        assert meta[key] == base[key], key  # same frame and ellipses: studies compare like with like


def test_airway_is_one_watertight_piece(narrow_mesh):
    mesh = trimesh.Trimesh(*narrow_mesh, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.body_count == 1 and mesh.euler_number == 2
    assert 55e-6 < mesh.volume < 62e-6  # the default's 59.9 cm^3 less the turbinate's new place


def test_turbinate_lower_edge_and_common_meatus(narrow_mesh):
    v, f = narrow_mesh

    def edge(x):
        """The lowest height at which the turbinate splits the modelled side's air in two."""
        return next(
            z - ZF
            for z in np.arange(ZF + 0.2 * MM, ZF + 8 * MM, 0.05 * MM)
            if len([iv for iv in air_intervals_on_line(v, f, x, z) if iv[0] + iv[1] > 2 * YMID]) >= 2
        )

    # 1 mm along the middle of the turbinate (measured 1.05 mm at 42-46 mm), higher where it tapers
    # toward its head (20 mm) and tail (65 mm): 1.8 mm at 30 mm, 2.45 mm at 58 mm
    assert edge(42 * MM) == pytest.approx(1 * MM, abs=0.15 * MM)
    assert edge(46 * MM) == pytest.approx(1 * MM, abs=0.15 * MM)
    assert 1.3 * MM < edge(30 * MM) < 2.5 * MM and 1.8 * MM < edge(58 * MM) < 3.2 * MM
    # the common meatus (turbinate to septum) keeps the default's 2.5 mm
    widths = []
    for z in np.arange(ZF + 3 * MM, ZF + 12 * MM, 0.1 * MM):
        first = next(iv for iv in air_intervals_on_line(v, f, 40 * MM, z) if iv[0] + iv[1] > 2 * YMID)
        widths.append(first[1] - first[0])
    assert min(widths) == pytest.approx(P.common_meatus_gap, abs=0.15 * MM)


def _grid_clearance(anatomy, s, e, step=0.25e-3, stop=2e-3, radius=1e-3):
    """min over each segment (grid distance) - radius, for lines (n, 3) -> (n,)."""
    d = e - s
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    n = int(np.ceil((length.max() - stop) / step)) + 1
    t = np.linspace(0.0, 1.0, n)[None, :] * (length - stop)[:, None]
    pts = s[:, None, :] + t[..., None] * u[:, None, :]
    dist, _ = anatomy.field("grid").query(pts.reshape(-1, 3))
    return dist.reshape(len(s), n).min(axis=1) - radius


def _lines(anatomy, x):
    return anatomy.nostril.point(x[:, :2]), anatomy.target_ellipse.point(x[:, 2:])


def test_no_straight_line_clears_the_swab(narrow):
    """Seeded search for the best straight line (2000 area-uniform lines on the grid field, then
    Nelder-Mead from the 4 best, checked with the exact clearance): it still penetrates. Measured:
    best -0.30 mm (docs/anatomy.md); the default phantom's best line clears by +0.81 mm."""
    from scipy.optimize import minimize
    from swabsim.anatomy import clearance

    rng = np.random.default_rng(0)
    r, th = np.sqrt(rng.random((2000, 2))), 2 * np.pi * rng.random((2000, 2))
    x = np.stack([r[:, 0] * np.cos(th[:, 0]), r[:, 0] * np.sin(th[:, 0]),
                  r[:, 1] * np.cos(th[:, 1]), r[:, 1] * np.sin(th[:, 1])], axis=1)  # fmt: skip
    c = _grid_clearance(narrow, *_lines(narrow, x))
    assert c.max() < 0

    def project(z):
        z = np.asarray(z, float).reshape(2, 2)
        return (z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1.0)).reshape(1, 4)

    best = -np.inf
    for i in np.argsort(-c)[:4]:
        res = minimize(
            lambda z: -_grid_clearance(narrow, *_lines(narrow, project(z)))[0],
            x[i],
            method="Nelder-Mead",
            options={"xatol": 1e-3, "fatol": 1e-6, "maxfev": 400},
        )
        s, e = _lines(narrow, project(res.x))
        best = max(best, clearance(narrow, s[0], e[0])["clearance_m"])
    assert best < -0.15 * MM


def test_floor_and_centre_lines_touch(narrow):
    from swabsim.anatomy import clearance
    from swabsim.anatomy.landmarks import floor_line

    tx = narrow.target_ellipse.center[0]
    lines = {
        "docs floor line": ((0.0, -2 * MM, -3 * MM), (tx, -2 * MM, -3 * MM)),  # the phantom's: +0.18 mm
        "floor_line()": floor_line(narrow.metadata),
        "centre to centre": (narrow.nostril.center, narrow.target_ellipse.center),
    }
    for name, (s, e) in lines.items():
        out = clearance(narrow, s, e)
        assert out["clearance_m"] < -1 * MM, name
        hits = [iv for iv in out["contact_intervals_m"] if 25 * MM < np.mean(iv) < 65 * MM]
        assert hits, (name, out["contact_intervals_m"])  # in contact along the inferior turbinate


def test_the_channel_along_the_floor_holds_the_swab(narrow):
    """A curved route exists: at every depth along the inferior turbinate some point of the medial
    floor channel lies more than the swab radius (with 0.3 mm to spare) from tissue (measured: the
    largest inscribed circle is narrowest at x = 40-44 mm, radius 1.63 mm, its centre 2.2-2.3 mm from
    the septum and 1.8-1.9 mm above the floor)."""
    ex = narrow.field("exact")
    ys = np.arange(-6.4, -2.0, 0.1) * MM
    zs = np.arange(-6.2, -2.0, 0.1) * MM
    Y, Z = (a.ravel() for a in np.meshgrid(ys, zs, indexing="ij"))
    radii = []
    for x in np.arange(24, 64, 4) * MM:
        d, _ = narrow.field("grid").query(np.stack([np.full(Y.size, x), Y, Z], axis=1))
        i = int(np.argmax(d))
        radii.append(ex.query(np.array([[x, Y[i], Z[i]]]))[0][0])
        assert Y[i] < -3.0 * MM and Z[i] < -2.5 * MM  # medial and low: beside the turbinate, on the floor
    assert min(radii) > 1.3 * MM
    assert min(radii) < 1.8 * MM  # ...and narrow
