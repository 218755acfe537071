"""The parametric phantom: regeneration, topology, dimensions against its parameters, variations."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError
from swabsim.anatomy import meshops
from swabsim.anatomy.landmarks import ray_last_hit
from swabsim.anatomy.phantom import PhantomParams, generate_phantom, metadata_json
from swabsim.anatomy.store import shipped_dir

from .conftest import air_intervals_on_line, section_loops, side_area

MM = 1e-3
P = PhantomParams()
ZF = -0.45 * P.nostril_height  # floor height
YMID = -0.5 * P.nostril_width - 0.5 * P.columella_width  # midline
YS = YMID + 0.5 * P.septum_thickness  # septal surface of the modelled (right) side


@pytest.fixture(scope="module")
def default():
    return generate_phantom()


def _side_intervals(v, f, x, z, y_mid=YMID, sign=1.0):
    return [(a, b) for a, b in air_intervals_on_line(v, f, x, z) if sign * (0.5 * (a + b) - y_mid) > 0]


def _gap(v, f, x, z_range, y_mid=YMID, sign=1.0):
    """Narrowest first air interval from the septum over heights z_range: the common meatus."""
    widths = []
    for z in np.arange(*z_range, 0.1 * MM):
        iv = _side_intervals(v, f, x, z, y_mid, sign)
        if iv:
            first = iv[0] if sign > 0 else iv[-1]
            widths.append(first[1] - first[0])
    return min(widths)


def _lower_edge(v, f, x, z_range):
    """Lowest height at which a turbinate splits the passage's air (two or more intervals)."""
    for z in np.arange(*z_range, 0.05 * MM):
        if len(_side_intervals(v, f, x, z)) >= 2:
            return z - ZF
    return None


def test_regenerating_gives_the_shipped_files(default):
    folder = shipped_dir()
    assert default.stl == (folder / "phantom.stl").read_bytes()
    assert metadata_json(default.metadata) == (folder / "phantom.json").read_text()
    again = generate_phantom()
    assert again.stl == default.stl and again.metadata == default.metadata


def test_generator_does_not_depend_on_numpy_cpu_dispatch(default):
    """numpy's AVX-512 (SVML) power / exp / arctan2 differ from libm in the last bit; the generator
    uses libm, so a run with those SIMD targets disabled gives the same bytes (the shipped
    valve_area_m2 once differed in its last digit for this reason)."""
    import hashlib
    import os
    import subprocess
    import sys

    code = (
        "import hashlib; from swabsim.anatomy.phantom import generate_phantom, metadata_json as m; "
        "p = generate_phantom({'septal_deviation': 0.003}); d = generate_phantom(); "
        "print(hashlib.sha256(d.stl).hexdigest(), hashlib.sha256(m(d.metadata).encode()).hexdigest(), "
        "hashlib.sha256(p.stl + m(p.metadata).encode()).hexdigest())"
    )
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    dev = generate_phantom({"septal_deviation": 0.003})
    here = [
        hashlib.sha256(default.stl).hexdigest(),
        hashlib.sha256(metadata_json(default.metadata).encode()).hexdigest(),
        hashlib.sha256(dev.stl + metadata_json(dev.metadata).encode()).hexdigest(),
    ]
    assert out.stdout.split() == here


def test_airway_is_one_watertight_piece(airway):
    v, f = airway
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.body_count == 1
    assert mesh.euler_number == 2  # a sphere: one closed pocket of air, capped at both nostrils
    assert 30e-6 < mesh.volume < 90e-6  # m^3: both passages and the nasopharynx


def test_tissue_is_one_watertight_piece_with_both_nostrils_open(tissue, pure_exact, shipped_meta):
    v, f = tissue
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.body_count == 1
    assert mesh.volume > 0
    # one tunnel: in through one nostril, out through the other, joined in the nasopharynx
    assert meshops.to_manifold(v, f).genus() == 1
    for key in ("nostril", "other_nostril"):
        c = np.asarray(shipped_meta[key]["center"])
        axis = np.linspace(-20 * MM, 3 * MM, 47)
        d, _ = pure_exact.query(c + axis[:, None] * np.array([1.0, 0.0, 0.0]))
        assert (d > 1.5 * MM).all(), f"{key}: blocked along its axis"
        # ...and there is tissue just beside the opening
        rim = c + np.array([1 * MM, 0.0, shipped_meta[key]["semi_axes"][0] + 2 * MM])
        assert pure_exact.query(rim[None])[0][0] < 0


def test_nostril_to_posterior_wall(airway, shipped_meta):
    v, f = airway
    hit, _ = ray_last_hit(v, f, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert hit[0] == pytest.approx(P.posterior_wall_x, abs=0.5 * MM)
    assert hit[0] == pytest.approx(shipped_meta["dimensions"]["nostril_to_posterior_wall_m"], abs=0.05 * MM)
    assert 90 * MM <= hit[0] <= 100 * MM


def test_nostril_ellipse_and_vestibule(airway):
    v, f = airway
    area = side_area(v, f, 0.05 * MM, YMID)
    assert area == pytest.approx(np.pi * P.nostril_height * P.nostril_width / 4, rel=0.03)

    def section(x):
        return next(lp for lp in section_loops(v, f, x) if lp[:, 0].mean() > YMID)

    # the vestibule rises backwards: its roof and its centre climb from the nostril to mid-depth
    assert section(8 * MM)[:, 1].max() > section(1 * MM)[:, 1].max() + 3 * MM
    centroid = meshops.polygon_area_moments(section(8 * MM))[1][1]
    assert centroid > meshops.polygon_area_moments(section(1 * MM))[1][1] + 1.5 * MM
    assert section(8 * MM)[:, 1].min() < ZF + 1 * MM  # its floor stays low, in line with the nasal floor


def test_valve_area(airway, shipped_meta):
    v, f = airway
    xs = np.arange(P.vestibule_depth - 3 * MM, P.valve_x + 5 * MM, 0.25 * MM)
    areas = np.array([side_area(v, f, x, YMID) for x in xs])
    nominal = shipped_meta["dimensions"]["valve_area_m2"]
    assert areas.min() == pytest.approx(nominal, rel=0.15)
    assert 0.5e-4 <= areas.min() <= 0.8e-4  # 0.5-0.8 cm^2
    assert 15 * MM <= xs[np.argmin(areas)] <= 20 * MM


def test_cavity_floor_gaps_and_turbinates(airway):
    v, f = airway
    x = 40 * MM
    height = (
        max(
            lp[:, 1].max()
            for xx in np.arange(30 * MM, 60 * MM, 2 * MM)
            for lp in section_loops(v, f, xx)
            if lp[:, 0].mean() > YMID
        )
        - ZF
    )
    assert height == pytest.approx(P.cavity_height, abs=0.5 * MM)
    floor = _side_intervals(v, f, x, ZF + 3 * MM)
    assert len(floor) == 1 and 10 * MM <= floor[0][1] - floor[0][0] <= 15 * MM
    # the septum is the (planar) medial wall, above the rounded floor corner
    for z in (ZF + 6 * MM, ZF + 20 * MM, ZF + 30 * MM):
        assert _side_intervals(v, f, x, z)[0][0] == pytest.approx(YS, abs=0.15 * MM)
    lo = P.inferior_turbinate_floor_gap
    gap = _gap(v, f, x, (ZF + lo, ZF + lo + 13 * MM))
    assert gap == pytest.approx(P.common_meatus_gap, abs=0.15 * MM)
    assert 1 * MM <= gap <= 4 * MM
    edge = _lower_edge(v, f, x, (ZF + 5 * MM, ZF + 14 * MM))
    assert edge == pytest.approx(lo, abs=0.2 * MM)
    assert 8 * MM <= edge <= 10 * MM
    mid = P.middle_turbinate_floor_gap
    assert _gap(v, f, 50 * MM, (ZF + mid, ZF + mid + 10 * MM)) == pytest.approx(
        P.common_meatus_gap, abs=0.2 * MM
    )


def test_inferior_turbinate_extent(airway):
    v, f = airway
    band = (ZF + 5 * MM, ZF + 20 * MM)
    assert _lower_edge(v, f, P.inferior_turbinate_start + 3 * MM, band) is not None
    assert _lower_edge(v, f, P.inferior_turbinate_end - 3 * MM, band) is not None
    assert _lower_edge(v, f, P.inferior_turbinate_start - 1.5 * MM, (ZF + 5 * MM, ZF + 12 * MM)) is None
    assert _lower_edge(v, f, P.inferior_turbinate_end + 1.5 * MM, (ZF + 5 * MM, ZF + 12 * MM)) is None


def test_choana_and_the_shared_nasopharynx(airway):
    v, f = airway
    loops = [lp for lp in section_loops(v, f, P.choana_x - 2 * MM) if lp[:, 0].mean() > YMID]
    assert len(loops) == 1
    h = loops[0][:, 1].max() - loops[0][:, 1].min()
    w = loops[0][:, 0].max() - loops[0][:, 0].min()
    assert h == pytest.approx(P.choana_height, abs=0.5 * MM)
    assert w == pytest.approx(P.choana_width, abs=0.5 * MM)
    # behind the choanae the two sides are one space
    shared = section_loops(v, f, 85 * MM)
    assert len(shared) == 1
    assert shared[0][:, 0].min() < YMID - 10 * MM and shared[0][:, 0].max() > YMID + 10 * MM


def test_floor_line_is_near_feasible_and_steep_lines_hit_turbinates(phantom):
    from swabsim.anatomy import clearance

    end_x = phantom.target_ellipse.center[0]
    floor = clearance(phantom, (0.0, -2 * MM, -3 * MM), (end_x, -2 * MM, -3 * MM))
    assert floor["clearance_m"] > -0.25 * MM  # near-feasible for a rigid 1 mm swab
    for pitch in (20.0, 30.0):
        t = np.deg2rad(pitch)
        end = np.array([np.cos(t), 0.0, np.sin(t)]) * 0.08
        out = clearance(phantom, (0.0, -2 * MM, -3 * MM), end)
        assert out["clearance_m"] < -2 * MM
        hits = [iv for iv in out["contact_intervals_m"] if 20 * MM < np.mean(iv) * np.cos(t) < 72 * MM]
        assert hits, out["contact_intervals_m"]


def test_septal_deviation_narrows_the_modelled_side(default):
    ph = generate_phantom(
        {"septal_deviation": 3 * MM, "septal_deviation_x": 30 * MM, "septal_deviation_z": 4 * MM}
    )
    v, f = ph.vertices, ph.faces
    v0, f0 = default.vertices, default.faces

    def walls(vv, ff, x):
        mine = _side_intervals(vv, ff, x, ZF + 4 * MM)[0][0]
        other = _side_intervals(vv, ff, x, ZF + 4 * MM, sign=-1.0)[-1][1]
        return mine, other

    (m1, o1), (m0, o0) = walls(v, f, 30 * MM), walls(v0, f0, 30 * MM)
    assert m1 - m0 == pytest.approx(3 * MM, abs=0.2 * MM)  # the bulge moves into the modelled side
    assert o1 - o0 == pytest.approx(3 * MM, abs=0.2 * MM)  # the septum keeps its thickness
    (m1, o1), (m0, o0) = walls(v, f, 65 * MM), walls(v0, f0, 65 * MM)
    assert abs(m1 - m0) < 0.05 * MM and abs(o1 - o0) < 0.05 * MM  # far from the bulge: unchanged
    assert ph.metadata["params"]["septal_deviation"] == 3 * MM


def test_turbinate_swelling_closes_the_gaps():
    ph = generate_phantom({"turbinate_swelling": 1 * MM})
    v, f = ph.vertices, ph.faces
    lo = P.inferior_turbinate_floor_gap
    assert _gap(v, f, 40 * MM, (ZF + lo - 2 * MM, ZF + lo + 13 * MM)) == pytest.approx(
        P.common_meatus_gap - 1 * MM, abs=0.2 * MM
    )
    assert _lower_edge(v, f, 40 * MM, (ZF + 5 * MM, ZF + 14 * MM)) == pytest.approx(
        lo - 1 * MM, abs=0.25 * MM
    )
    assert ph.metadata["dimensions"]["common_meatus_gap_m"] == pytest.approx(P.common_meatus_gap - 1 * MM)


def test_valve_width_changes_the_valve_area(shipped_meta):
    ph = generate_phantom({"valve_width": 5 * MM})
    v, f = ph.vertices, ph.faces
    xs = np.arange(P.vestibule_depth - 3 * MM, P.valve_x + 5 * MM, 0.25 * MM)
    measured = min(side_area(v, f, x, YMID) for x in xs)
    nominal = ph.metadata["dimensions"]["valve_area_m2"]
    assert measured == pytest.approx(nominal, rel=0.15)
    assert nominal < 0.85 * shipped_meta["dimensions"]["valve_area_m2"]


def test_scale_and_side():
    big = generate_phantom({"scale": 1.1})
    hit, _ = ray_last_hit(big.vertices, big.faces, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert hit[0] == pytest.approx(
        1.1 * generate_phantom().metadata["dimensions"]["nostril_to_posterior_wall_m"], abs=0.1 * MM
    )
    assert big.metadata["nostril"]["semi_axes"][0] == pytest.approx(1.1 * P.nostril_height / 2)
    left = generate_phantom({"side": "left"})
    assert left.metadata["medial_direction"] == [0.0, 1.0, 0.0]
    assert left.metadata["septum_plane"]["point"][1] == pytest.approx(-YMID)
    first = [
        (a, b)
        for a, b in air_intervals_on_line(left.vertices, left.faces, 40 * MM, ZF + 6 * MM)
        if 0.5 * (a + b) < -YMID
    ][-1]
    assert first[1] == pytest.approx(-YS, abs=0.2 * MM)  # the septum is at +y for the left side


@pytest.mark.parametrize(
    "params, field",
    [
        ({"valve_x": 0.001}, "valve_x"),
        ({"septal_deviation": 0.02}, "septal_deviation"),
        ({"choana_x": 0.063}, "choana_x"),
        ({"scale": float("nan")}, "scale"),
        ({"unknown": 1}, "unknown"),
    ],
)
def test_bad_parameters_are_refused_by_name(params, field):
    with pytest.raises(ValidationError) as err:
        PhantomParams(**params)
    assert field in str(err.value)
