"""Label-volume import on the real CBCT airway and on small synthetic volumes (issue 9)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from .conftest import cbct_axes

HAND = Path(__file__).with_name("hand_landmarks.json")


def _to_lps(meta, p):
    t = meta["transform"]
    rot, origin = np.array(t["rotation"]), np.array(t["origin"])
    return (rot.T @ np.asarray(p, float) + origin) / t["factor"]  # mm


def _dir_lps(meta, d):
    return np.array(meta["transform"]["rotation"]).T @ np.asarray(d, float)


def _angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(min(1.0, c))))


def test_real_case_import_metadata(real_import):
    # how long the import takes is the bench row real_import_s, not an assert (machines differ)
    res, (wall, cpu) = real_import
    print(f"import without the grid: {wall:.1f} s wall, {cpu:.1f} s CPU")
    meta = res.metadata
    vol = meta["source"]["volume"]
    assert meta["source"]["format"] == "nifti" and meta["source"]["orientation"] == "LPS"
    assert vol["surface"]["marching_cubes_faces"] > 350_000
    assert vol["surface"]["faces"] <= 250_000
    assert vol["surface"]["mesh_specks_dropped"] >= 20
    for k in ("nostril", "other_nostril", "target", "palate_plane", "septum_plane"):
        assert k in meta
    # the open pharynx bottom is a free outlet, pointing down
    assert any(o["outward"][2] < -0.9 for o in meta["outlets"])
    cut = [c for c in vol["field_of_view_cuts"] if c["end"] == "bottom"]
    assert cut and cut[0]["kept_open"]


def test_septal_leaks_are_closed_and_reported(real_import):
    leaks = real_import[0].metadata["source"]["volume"]["septal_leaks"]
    pieces = leaks["closed"] + leaks["contacts"]
    where = [p["behind_tip_mm"] for p in pieces] + [p["from_mm"] for p in pieces]
    for d in (3.0, 15.0, 20.0, 31.0):  # the README's leaks
        assert min(abs(w - d) for w in where) <= 3.0, (d, sorted(where))
    assert len(leaks["closed"]) >= 4
    assert all(p["area_mm2"] <= 12.0 for p in leaks["closed"])
    assert 60.0 <= leaks["choanae_behind_tip_mm"] <= 72.0


def test_sides_are_separated_in_front_of_the_choanae(real_path):
    from scipy import ndimage
    from swabsim.anatomy.volume import load_volume, mask_of
    from swabsim.anatomy.volume_septum import close_septal_leaks

    vol = load_volume(real_path)
    mask = mask_of(vol, 1)
    axes = cbct_axes(vol)
    before = ndimage.label(mask[:, : 50 + 2 * 55, :], structure=np.ones((3, 3, 3)))[1]
    out, _sides, rep = close_septal_leaks(mask, axes)
    wall = int(50 + 2 * rep["septum_wall_to_mm"]) - 1
    lab, n = ndimage.label(out[:, :wall, :], structure=np.ones((3, 3, 3)))
    sizes = np.sort(np.bincount(lab.ravel())[1:])[::-1]
    assert before >= 1 and n >= 2 and sizes[1] > 0.3 * sizes[0], (n, sizes[:3])
    assert rep["closed_voxels"] < 0.01 * mask.sum()


def test_landmarks_match_the_hand_checked_set(real_import):
    meta = real_import[0].metadata
    hand = json.loads(HAND.read_text())
    lps = lambda ijk: 0.5 * np.asarray(ijk, float)
    errs = {}
    # the openings on the underside of the vestibules (the insertion ellipses are the coronal sections
    # at the top of the vestibules: test_real_insertion.py)
    openings = meta["source"]["volume"]["landmarks"]["nostril_openings"]
    errs["nostril_right_mm"] = np.linalg.norm(
        np.asarray(openings["right"]["center"]) - lps(hand["nostril_right"]["ijk"])
    )
    errs["nostril_left_mm"] = np.linalg.norm(
        np.asarray(openings["left"]["center"]) - lps(hand["nostril_left"]["ijk"])
    )
    errs["target_mm"] = np.linalg.norm(
        _to_lps(meta, meta["target"]["center"]) - lps(hand["target_right"]["ijk"])
    )
    # septum plane: hand gap centres fitted by i = a + b j + c k
    g = np.array(hand["septum_gap_centres"]["ijk"], float)
    coef, *_ = np.linalg.lstsq(np.c_[np.ones(len(g)), g[:, 1], g[:, 2]], g[:, 0], rcond=None)
    n_hand = np.array([1.0, -coef[1], -coef[2]])
    n_est = _dir_lps(meta, meta["septum_plane"]["normal"])
    errs["septum_deg"] = _angle(n_hand, n_est)
    p_est = _to_lps(meta, meta["septum_plane"]["point"])
    errs["septum_offset_mm"] = float(np.abs((lps(g) - p_est) @ (n_est / np.linalg.norm(n_est))).mean())
    # palate: hand floor points, a line in the sagittal direction
    fp = lps(hand["floor_points"]["ijk"])
    slope, icpt = np.polyfit(fp[:, 1], fp[:, 2], 1)
    n_pal_hand = np.array([0.0, -slope, 1.0])
    n_pal = _dir_lps(meta, meta["palate_plane"]["normal"])
    errs["palate_deg"] = _angle(n_pal_hand, n_pal)
    p_pal = _to_lps(meta, meta["palate_plane"]["point"])
    errs["palate_height_mm"] = abs(p_pal[2] - (icpt + slope * p_pal[1]))
    print("landmark errors", {k: round(float(v), 2) for k, v in errs.items()})
    for k, v in errs.items():
        assert v <= (5.0 if k.endswith("deg") else 3.0), (k, v, errs)


def test_landmarks_and_target_avoid_the_sinuses(real_import):
    meta = real_import[0].metadata
    rep = meta["source"]["volume"]["landmarks"]
    assert rep["sinus_cm3"] > 5.0  # maxillary, ethmoid, sphenoid air is in the label
    assert rep["target_sinus_voxels_within_3mm"] == 0
    t = meta["target"]
    assert 60e-3 <= t["center"][0] <= 100e-3  # on the posterior nasopharyngeal wall
    assert t["normal"][0] < -0.5  # facing the nostril
    assert abs(meta["other_nostril"]["center"][1]) > 8e-3  # two nostrils, either side of the septum


# ------------------------------------------------------------------------------------------------
# synthetic volumes


def _nifti(path, data, spacing=0.5):
    import nibabel as nib

    aff = np.diag([-spacing, -spacing, spacing, 1.0])
    nib.save(nib.Nifti1Image(data, aff), str(path))
    return path


def _stored():
    from swabsim.anatomy.store import anatomies_dir

    d = anatomies_dir()
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def _box(shape=(20, 20, 20), dtype=np.int16):
    a = np.zeros(shape, dtype)
    a[5:15, 5:15, 5:15] = 1
    return a


@pytest.mark.parametrize(
    "case, message",
    [
        ("absent_label", "has no voxel of label 7"),
        ("empty", "has no voxel of label 1"),
        ("empty_all", "is empty"),
        ("two_d", "a label volume must be 3-D"),
        ("float", "not a label volume"),
        ("spacing", "absurd"),
        ("too_big", "over the limit"),
        ("tiny", "no nasal airway is that small"),
    ],
)
def test_bad_volumes_are_refused_and_store_nothing(tmp_path, monkeypatch, case, message):
    from swabsim.anatomy import volume
    from swabsim.anatomy.importer import ImportRefused, import_mesh

    label, p = "1", tmp_path / f"{case}.nii.gz"
    if case == "absent_label":
        _nifti(p, _box())
        label = "7"
    elif case == "empty":
        _nifti(p, np.zeros((20, 20, 20), np.int16))
    elif case == "empty_all":
        _nifti(p, np.zeros((20, 20, 20), np.int16))
        label = "all"
    elif case == "two_d":
        _nifti(p, np.ones((20, 20), np.int16))
    elif case == "float":
        _nifti(p, np.random.default_rng(0).normal(size=(20, 20, 20)).astype(np.float32))
    elif case == "spacing":
        _nifti(p, _box(), spacing=50.0)
    elif case == "too_big":
        monkeypatch.setattr(volume, "MAX_VOXELS", 1000)
        _nifti(p, _box())
    elif case == "tiny":
        a = np.zeros((20, 20, 20), np.int16)
        a[5:12, 5:12, 5:12] = 1  # 343 voxels, 43 mm^3
        _nifti(p, a)
    before = _stored()
    with pytest.raises(ImportRefused, match=message):
        import_mesh(p, f"bad_{case}", reader_options={"label": label}, build_fields=False)
    assert _stored() == before


def test_nrrd_lps_and_ras_and_nifti_agree(tmp_path):
    import nrrd
    from swabsim.anatomy.volume import load_volume

    a = _box()
    a[6, 7, 8] = 2
    _nifti(tmp_path / "a.nii", a)
    lps = {
        "space": "left-posterior-superior",
        "space directions": np.diag([0.5, 0.5, 0.5]),
        "space origin": np.zeros(3),
    }
    nrrd.write(str(tmp_path / "lps.nrrd"), a, lps)
    ras = {
        "space": "right-anterior-superior",
        "space directions": np.diag([-0.5, -0.5, 0.5]),
        "space origin": np.zeros(3),
    }
    nrrd.write(str(tmp_path / "ras.nrrd"), a, ras)
    pts = []
    for name in ("a.nii", "lps.nrrd", "ras.nrrd"):
        v = load_volume(tmp_path / name)
        pts.append(v.to_lps(np.argwhere(v.data == 2)[0]))
    np.testing.assert_allclose(pts[0], [3.0, 3.5, 4.0])
    np.testing.assert_allclose(pts[1], pts[0])
    np.testing.assert_allclose(pts[2], pts[0])


def test_left_side_landmarks(real_path):
    from swabsim.anatomy.volume import read_volume

    right = json.loads((HAND).read_text())
    s = read_volume(real_path, side="left")
    m = s.source["landmarks"]
    opening = s.source["volume"]["landmarks"]["nostril_openings"]["left"]
    assert (
        np.linalg.norm(np.asarray(opening["center"]) - 0.5 * np.asarray(right["nostril_left"]["ijk"])) <= 3.0
    )
    # the left insertion ellipse: the coronal section at the top of the left vestibule, facing back
    assert m["nostril"]["normal"][1] > 0.99  # posterior (+P)
    assert m["nostril"]["center"][0] > m["septum_plane"]["point"][0]  # on the patient's left (+L)
    assert m["septum_plane"]["normal"][0] > 0.9  # from the septum toward the patient's left (+L)
    assert 60.0 <= s.source["volume"]["landmarks"]["target_behind_tip_mm"] <= 100.0
    assert s.source["volume"]["landmarks"]["target_sinus_voxels_within_3mm"] == 0


def test_cli_label_flag_refuses_an_absent_label(tmp_path):
    import subprocess
    import sys

    p = _nifti(tmp_path / "box.nii.gz", _box())
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "swabsim",
            "anatomy",
            "import",
            str(p),
            "--name",
            "cli_bad",
            "--label",
            "7",
            "--no-fields",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert "has no voxel of label 7" in r.stderr and "labels present: [1]" in r.stderr
