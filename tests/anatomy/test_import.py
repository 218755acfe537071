"""The mesh import pipeline: round trips of the phantom's own STL (moved, rotated, scaled, opened, in
other formats), landmark overrides, stored anatomies, and refusals that store nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from swabsim.anatomy import UnknownAnatomyError, get_anatomy, list_anatomies
from swabsim.anatomy.importer import ImportRefused, build_phantom, import_mesh
from swabsim.anatomy.phantom import generate_phantom
from swabsim.anatomy.store import anatomies_dir, remove_anatomy

MM = 1e-3


def landmark_errors(meta: dict, ref: dict, scale: float = 1.0) -> dict:
    """Distances (m) between landmark points, and plane angles (deg) and offsets (m)."""
    out = {}
    for k in ("nostril", "target", "other_nostril"):
        out[k] = float(np.linalg.norm(np.subtract(meta[k]["center"], np.multiply(ref[k]["center"], scale))))
        out[k + "_deg"] = float(
            np.degrees(np.arccos(np.clip(np.dot(meta[k]["normal"], ref[k]["normal"]), -1, 1)))
        )
        out[k + "_semi"] = float(
            np.abs(np.subtract(meta[k]["semi_axes"], np.multiply(ref[k]["semi_axes"], scale))).max()
        )
    for k in ("columella", "ala"):
        out[k] = float(np.linalg.norm(np.subtract(meta[k], np.multiply(ref[k], scale))))
    for k in ("palate_plane", "septum_plane"):
        n0 = np.asarray(ref[k]["normal"])
        out[k + "_deg"] = float(np.degrees(np.arccos(np.clip(np.dot(meta[k]["normal"], n0), -1, 1))))
        out[k] = float(abs(np.dot(np.subtract(meta[k]["point"], np.multiply(ref[k]["point"], scale)), n0)))
    return out


def assert_recovered(meta, ref, scale=1.0, tol=2 * MM, tol_deg=2.0):
    err = landmark_errors(meta, ref, scale)
    bad = {k: v for k, v in err.items() if (v > tol_deg if k.endswith("_deg") else v > tol)}
    assert not bad, f"landmarks off: {bad}"


def stored():
    root = anatomies_dir()
    return sorted(p.name for p in root.iterdir()) if root.exists() else []


def test_round_trip_of_the_shipped_stl(shipped_meta):
    from swabsim.anatomy.store import shipped_dir

    res = import_mesh(shipped_dir() / "phantom.stl", name="roundtrip", units="m", build_fields=False)
    assert_recovered(res.metadata, shipped_meta)
    assert res.metadata["kind"] == "imported" and res.metadata["units"] == "m"
    assert np.allclose(res.metadata["transform"]["rotation"], np.eye(3), atol=1e-3)
    assert "roundtrip" in list_anatomies()
    assert (res.path / "airway.stl").is_file() and (res.path / "anatomy.json").is_file()


@pytest.mark.parametrize("case", ["rotated_mm_stl", "scaled_ply", "cm_obj"])
def test_moved_rotated_and_scaled_copies(tmp_path, airway, shipped_meta, case):
    v, f = airway
    rot = Rotation.from_euler("xyz", [25, -40, 70], degrees=True).as_matrix()
    vv, units, scale, expect, fmt = {
        "rotated_mm_stl": ((v @ rot.T + [0.03, -0.2, 0.11]) * 1000, "mm", 1.0, 1.0, "stl"),
        "scaled_ply": (v * 1.1, "m", 1.0, 1.1, "ply"),
        "cm_obj": (v @ rot.T * 100, None, 1.0, 1.0, "obj"),  # units guessed from the size
    }[case]
    path = tmp_path / f"copy.{fmt}"
    trimesh.Trimesh(vv, f, process=False).export(path)
    res = import_mesh(path, name=case, units=units, scale=scale, build_fields=False)
    assert_recovered(res.metadata, shipped_meta, scale=expect)
    if units is None:
        assert res.metadata["source"]["units"] == "cm" and res.metadata["source"]["units_guessed"]


def test_open_mesh_gets_its_nostrils_closed_and_fitted(tmp_path, airway, shipped_meta):
    v, f = airway
    caps = np.abs(v[f][:, :, 0]).max(axis=1) < 1e-9  # the two flat nostril caps at x = 0
    path = tmp_path / "open.stl"
    trimesh.Trimesh(v, f[~caps], process=False).export(path)
    res = import_mesh(path, name="opened", build_fields=False)
    assert res.report["repair"]["filled_openings"] == 2
    assert res.metadata["nostril"]["source"] == "hole"
    assert_recovered(res.metadata, shipped_meta)


def test_variant_with_a_deviated_septum(tmp_path):
    ph = generate_phantom(
        {"septal_deviation": 2 * MM, "septal_deviation_x": 35 * MM, "turbinate_swelling": 0.5 * MM}
    )
    path = tmp_path / "deviated.stl"
    path.write_bytes(ph.stl)
    res = import_mesh(path, name="deviated", units="m", build_fields=False)
    assert_recovered(res.metadata, ph.metadata)


def test_import_with_fields_and_overrides(tmp_path, airway, shipped_meta):
    v, f = airway
    path = tmp_path / "mm.stl"
    trimesh.Trimesh(v * 1000, f, process=False).export(path)
    target = dict(shipped_meta["target"])
    target = {
        "center": [c * 1000 for c in target["center"]],
        "normal": target["normal"],
        "semi_axes": [4.0, 4.0],
    }
    res = import_mesh(
        path, name="withfields", units="mm", landmarks=json.dumps({"target": target}), voxel=1 * MM
    )
    assert res.metadata["target"]["semi_axes"] == pytest.approx([4 * MM, 4 * MM])
    assert np.allclose(res.metadata["target"]["center"], shipped_meta["target"]["center"], atol=0.1 * MM)
    assert any("target" in n for n in res.metadata["notes"])
    a = get_anatomy("withfields")
    assert a.metadata["kind"] == "imported" and a.field("grid").spacing == 1 * MM
    d, _ = a.field("grid").query(
        np.array([[0.04, -2 * MM, -3 * MM], [0.04, -8 * MM, 10 * MM], [-0.05, 0, 0]])
    )
    assert d[0] > 0 and d[1] < 0 and d[2] > 0  # floor air, septum tissue, in front of the face air
    de, _ = a.field("exact").query(np.array([[0.04, -2 * MM, -3 * MM]]))
    assert de[0] == pytest.approx(d[0], abs=0.5 * MM)
    assert a.target().reached(np.asarray(shipped_meta["target"]["center"])[None])[0]


def test_build_variant_is_stored_and_listed():
    res = build_phantom(
        '{"valve_width": 0.005, "turbinate_swelling": 0.001}', name="swollen", build_fields=False
    )
    assert res.metadata["kind"] == "built"
    assert res.report["changed"] == {"valve_width": 0.005, "turbinate_swelling": 0.001}
    a = get_anatomy("swollen")
    assert a.metadata["params"]["valve_width"] == 0.005
    assert a.nostril.center == (0.0, 0.0, 0.0)


# --- refusals: a clear message, and nothing stored ---------------------------------------------


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_bytes(data) if isinstance(data, bytes) else p.write_text(data)
    return p


def _two_pieces(airway, gap):
    v, f = airway
    other = trimesh.creation.icosphere(subdivisions=3, radius=gap[1])
    vv = np.concatenate([v, np.asarray(other.vertices) + [0.05, 0.03 + gap[0], 0.0]])
    ff = np.concatenate([f, np.asarray(other.faces) + len(v)])
    return trimesh.Trimesh(vv, ff, process=False)


@pytest.mark.parametrize(
    "case, message",
    [
        ("empty", "is empty"),
        ("garbage", "not a readable STL"),
        ("nan", "NaN or infinite"),
        ("sheet", "enclose no volume|encloses no volume"),
        ("absurd", "absurd size"),
        ("too_big", "over the limit"),
        ("pieces", "--keep-largest"),
        ("non_manifold", "non-manifold"),
        ("unknown_format", "unknown format"),
        ("bad_landmarks", "landmarks.nostril"),
        ("bad_units", "units"),
    ],
)
def test_bad_files_are_refused_and_nothing_is_stored(tmp_path, airway, case, message):
    before = stored()
    kwargs = {"build_fields": False}
    if case == "empty":
        path = _write(tmp_path, "a.stl", b"")
    elif case == "garbage":
        path = _write(
            tmp_path, "a.stl", bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8))
        )
    elif case == "nan":
        path = _write(
            tmp_path,
            "a.stl",
            "solid x\nfacet normal 0 0 1\nouter loop\nvertex nan 0 0\nvertex 1 0 0\n"
            "vertex 0 1 0\nendloop\nendfacet\nendsolid x\n",
        )
    elif case == "sheet":
        path = tmp_path / "a.stl"
        n = 11  # an open 5 cm square sheet of 200 triangles
        xy = np.stack(
            np.meshgrid(np.linspace(0, 0.05, n), np.linspace(0, 0.05, n), indexing="ij"), -1
        ).reshape(-1, 2)
        quads = [
            (i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j)
            for i in range(n - 1)
            for j in range(n - 1)
        ]
        faces = [(a, b, c) for a, b, c, _ in quads] + [(a, c, d) for a, _, c, d in quads]
        trimesh.Trimesh(np.column_stack([xy, np.zeros(len(xy))]), faces, process=False).export(path)
    elif case == "absurd":
        path = tmp_path / "a.stl"
        trimesh.Trimesh(airway[0] * 1000, airway[1], process=False).export(path)
        kwargs["units"] = "m"  # a 95 m nose
    elif case == "too_big":
        path = tmp_path / "a.stl"
        trimesh.Trimesh(*airway, process=False).export(path)
        kwargs["max_bytes"] = 100_000
    elif case == "pieces":
        path = tmp_path / "a.stl"
        _two_pieces(airway, (0.02, 0.012)).export(path)
    elif case == "non_manifold":
        a = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
        b = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
        b.apply_translation([0.05, 0.05, 0.0])  # shares one edge with a
        path = tmp_path / "a.stl"
        trimesh.util.concatenate([a, b]).export(path)
    elif case == "unknown_format":
        path = _write(tmp_path, "a.vtk", "# vtk DataFile")
    elif case == "bad_landmarks":
        path = tmp_path / "a.stl"
        trimesh.Trimesh(*airway, process=False).export(path)
        kwargs["landmarks"] = {
            "nostril": {"center": [0, 0], "normal": [1, 0, 0], "semi_axes": [0.007, 0.004]}
        }
    elif case == "bad_units":
        path = tmp_path / "a.stl"
        trimesh.Trimesh(*airway, process=False).export(path)
        kwargs["units"] = "inch"
    with pytest.raises(ImportRefused, match=message):
        import_mesh(path, name=f"bad_{case}", **kwargs)
    assert stored() == before
    assert f"bad_{case}" not in list_anatomies()


def test_keep_largest_accepts_a_mesh_with_a_loose_piece(tmp_path, airway, shipped_meta):
    path = tmp_path / "two.stl"
    _two_pieces(airway, (0.02, 0.012)).export(path)
    res = import_mesh(path, name="largest", keep_largest=True, build_fields=False)
    assert res.metadata["repair"]["dropped_pieces"] == 1
    assert_recovered(res.metadata, shipped_meta)


@pytest.mark.parametrize(
    "name, message",
    [
        ("phantom", "built-in"),
        ("bent_tube", "built-in"),
        ("9lives", "must start with a letter"),
        ("a/b", "must start"),
    ],
)
def test_names_are_checked_first(airway, tmp_path, name, message):
    with pytest.raises(ValueError, match=message):
        import_mesh(tmp_path / "never-read.stl", name=name)


def test_existing_names_need_overwrite():
    build_phantom({}, name="twice", build_fields=False)
    assert get_anatomy("twice").metadata["params"]["scale"] == 1.0  # loaded (and cached) before the overwrite
    with pytest.raises(ValueError, match="already exists"):
        build_phantom({}, name="twice", build_fields=False)
    res = build_phantom({"scale": 1.05}, name="twice", overwrite=True, build_fields=False)
    assert get_anatomy("twice").metadata["params"]["scale"] == 1.05
    assert res.path.name == "twice"
    assert not [p for p in anatomies_dir().iterdir() if p.name.startswith(".")]
    remove_anatomy("twice")
    with pytest.raises(UnknownAnatomyError, match="twice"):
        get_anatomy("twice")
