"""Insertion geometry on the real CBCT airway: the nostril ellipse at the top of the vestibule, the
tissue in front of it, rigid-line clearance, and the same surface imported as an STL (issue 9)."""

from __future__ import annotations

import numpy as np

MM = 1e-3


def test_nostril_ellipse_is_the_coronal_section_at_the_top_of_the_vestibule(real_import):
    meta = real_import[0].metadata
    rep = meta["source"]["volume"]["landmarks"]
    n = meta["nostril"]
    np.testing.assert_allclose(n["center"], [0.0, 0.0, 0.0], atol=1e-12)  # the frame's origin
    np.testing.assert_allclose(n["normal"], [1.0, 0.0, 0.0], atol=1e-9)  # posterior, along the palate
    e = rep["nostril_ellipses"]["right"]
    assert 5.0 <= e["behind_tip_mm"] <= 20.0, e  # measured 10.0 mm
    assert abs(e["center_above_floor_mm"]) <= 3.0, e  # at the level of the nasal floor (measured -1.6 mm)
    assert 60.0 <= e["area_mm2"] <= 250.0, e  # measured 123.5 mm^2 (the phantom's nostril: 99 mm^2)
    assert 2e-3 <= min(n["semi_axes"]) and max(n["semi_axes"]) <= 12e-3, n["semi_axes"]
    # the opening on the underside lies well below the floor (downward-facing nostrils)
    floor_z = meta["palate_plane"]["point"][2]
    t = meta["transform"]
    rot, origin = np.array(t["rotation"]), np.array(t["origin"])
    opening = rot @ (t["factor"] * np.asarray(rep["nostril_openings"]["right"]["center"]) - origin)
    assert opening[2] < floor_z - 5 * MM, (opening, floor_z)
    # the other nostril: the left vestibule's top, about as far back, on the septum's other side
    o = meta["other_nostril"]
    assert abs(o["center"][0]) <= 3 * MM and o["center"][1] < -8 * MM
    np.testing.assert_allclose(o["normal"], [1.0, 0.0, 0.0], atol=1e-9)


def test_the_start_is_not_blocked(real_anatomy):
    """The swab starts in air at the nostril ellipse, its shaft in the free air in front of the cut."""
    from swabsim.anatomy.landmarks import floor_line

    grid = real_anatomy.field("grid")
    start, end = (np.asarray(p) for p in floor_line(real_anatomy.metadata))
    u = (end - start) / np.linalg.norm(end - start)
    d0, _ = grid.query(start[None])
    assert d0[0] > 0.0, d0  # the tip starts in air
    shaft = start - np.linspace(1 * MM, 0.15, 150)[:, None] * u  # behind the tip, out of the nose
    d, _ = grid.query(shaft)
    assert d.min() >= 1 * MM, d.min()  # clear of any tissue for a 1 mm swab
    # the centre of the ellipse too, and points 3 mm into the passage
    dc, _ = grid.query(np.array([[0.0, 0.0, 0.0], [3 * MM, 0.0, 0.0]]))
    assert (dc > 0).all(), dc


def test_no_straight_line_clears_a_1mm_swab(real_anatomy):
    """Rigid-line clearance from the nostril ellipse to the target (README figures): the passages are
    slits beside an S-shaped septum, so every straight line penetrates; measured best -1.87 mm."""
    from swabsim.anatomy import clearance
    from swabsim.anatomy.landmarks import floor_line

    meta = real_anatomy.metadata
    r = clearance(real_anatomy, *floor_line(meta))
    print("floor line clearance", r["clearance_m"], r["closest_at_m"])
    assert -4.0 * MM <= r["clearance_m"] <= -2.5 * MM, r  # measured -3.35 mm, at 19 mm
    assert 10 * MM <= r["closest_at_m"] <= 30 * MM, r  # the valve and the front of the inferior meatus
    # a grid of lines between the two disks: none feasible; the best within tolerance of the optimum
    grid = real_anatomy.field("grid")

    def disk(e, n):
        c, (a0, a1), (s0, s1) = np.asarray(e["center"]), np.asarray(e["axes"]), e["semi_axes"]
        u, w = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
        m = u**2 + w**2 <= 1
        return c + u[m, None] * s0 * a0 + w[m, None] * s1 * a1

    best = -np.inf
    ends = disk(meta["target"], 7)
    for s in disk(meta["nostril"], 9):
        v = ends - s
        length = np.linalg.norm(v, axis=1)
        t = np.linspace(0.0, 1.0, 400)
        pts = s + (t[None, :, None] * (length - 2 * MM)[:, None, None]) * (v / length[:, None])[:, None, :]
        d, _ = grid.query(pts.reshape(-1, 3))
        best = max(best, float(d.reshape(len(ends), -1).min(axis=1).max()) - 1 * MM)
    print("best sampled line clearance", best)
    assert -2.5 * MM <= best < 0.0, best


def test_the_same_surface_as_an_stl_imports_through_the_mesh_path(real_surface, real_import, tmp_path):
    """The reader's surface written as a binary STL (LPS mm) goes through the mesh path: repaired, its
    open bottom filled and kept as an outlet; with the volume's landmarks it gives the same frame,
    nostril and target."""
    from swabsim.anatomy import meshops
    from swabsim.anatomy.importer import import_mesh

    surf, marks, _ = real_surface
    stl = tmp_path / "cbct_surface.stl"
    stl.write_bytes(meshops.stl_bytes(surf.vertices, surf.faces, header="cbct reader surface, LPS mm"))
    res = import_mesh(stl, "cbct_stl", units="mm", landmarks=marks, build_fields=False)
    ref = real_import[0].metadata
    meta = res.metadata
    assert meta["source"]["format"] == "stl" and not meta["source"]["units_guessed"]
    assert meta["repair"]["filled_openings"] == ref["repair"]["filled_openings"] >= 1
    assert len(meta["outlets"]) == len(ref["outlets"])
    assert any(o["outward"][2] < -0.9 for o in meta["outlets"])
    np.testing.assert_allclose(meta["transform"]["rotation"], ref["transform"]["rotation"], atol=1e-9)
    np.testing.assert_allclose(meta["transform"]["origin"], ref["transform"]["origin"], atol=1e-9)
    for key in ("nostril", "other_nostril", "target"):
        np.testing.assert_allclose(meta[key]["center"], ref[key]["center"], atol=1e-6)  # 1 um (float32 STL)
        np.testing.assert_allclose(meta[key]["normal"], ref[key]["normal"], atol=1e-9)
    assert abs(res.report["faces"] - real_import[0].report["faces"]) <= 0.001 * real_import[0].report["faces"]
