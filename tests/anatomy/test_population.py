"""Label sets, NasalSeg-style volumes (anisotropic, cropped, touching cavity labels, islands, header
faults) and the population import and report, on a small synthetic volume (tests/anatomy/nasalseg_like.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import nasalseg_like as ns
from swabsim.anatomy.importer import ImportRefused
from swabsim.anatomy.volume import LabelVolume, SideRefused, mask_of, parse_label, read_volume
from swabsim.cli import main


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def volumes(tmp_path_factory):
    d = tmp_path_factory.mktemp("nasalseg_like")
    return {
        f: ns.write_nrrd(d / f"{f or 'good'}.nrrd", fault=f) for f in (None, "reversed_z", "slice_spacing")
    }


@pytest.fixture(scope="module")
def good(volumes):
    return read_volume(volumes[None], label="3,4,5")


def test_label_sets_are_parsed_and_checked():
    assert parse_label("3,4,5") == (3, 4, 5)
    assert parse_label(" 3 , 5,3") == (3, 5)
    assert parse_label(2) == (2,)
    assert parse_label([4, 5]) == (4, 5)
    assert parse_label("ALL") == "all"
    for bad in ("3,x", "", "0", "-1", "3,,4"):
        with pytest.raises(ImportRefused, match="^label: "):
            parse_label(bad)
    vol = LabelVolume(np.array([[[0, 3], [4, 5]]], np.int16), np.eye(4))
    assert mask_of(vol, "3,5").sum() == 2
    assert mask_of(vol, "all").sum() == 3
    with pytest.raises(ImportRefused, match=r"no voxel of label 7; labels present: \[3, 4, 5\]"):
        mask_of(vol, "3,7")


def test_nasalseg_like_volume_gets_its_landmarks(good):
    rep = good.source["volume"]
    lm = rep["landmarks"]
    # anisotropic voxels resampled to cubes of the smallest spacing
    assert rep["resampled"]["resampled_to_mm"] == pytest.approx(0.6)
    # the touching cavity labels are walled off from each other; the detached island is dropped
    assert rep["septal_leaks"]["walled_voxels"] > 100
    assert rep["septal_leaks"]["passages_from_labels"] == {"right": 3, "left": 4, "pharynx": 5}
    assert rep["dropped_voxels"] > 0
    # the choanae at the front of the pharynx label (74 mm - tip 5 mm = 69 mm); the target on the
    # posterior wall (96 mm - 5 mm = 91 mm behind the tip), within a voxel or two
    assert lm["choanae_behind_tip_mm"] == pytest.approx(69.0, abs=1.5)
    assert lm["target_behind_tip_mm"] == pytest.approx(91.0, abs=1.5)
    marks = good.source["landmarks"]
    assert set(marks) >= {"nostril", "other_nostril", "target", "palate_plane", "septum_plane"}
    # the right nostril on the right (LPS: smaller x), the other on the left, the septum between
    assert (
        marks["nostril"]["center"][0]
        < marks["septum_plane"]["point"][0]
        < marks["other_nostril"]["center"][0]
    )
    length = np.linalg.norm(np.subtract(marks["target"]["center"], marks["nostril"]["center"]))
    assert 75.0 < length < 90.0
    # palate normal superior, septum normal left-right (the box is axis-aligned)
    assert marks["palate_plane"]["normal"][2] > 0.99
    assert abs(marks["septum_plane"]["normal"][0]) > 0.99
    # the passage 2 mm above the floor is the slit's width (8.5 mm, the vestibule 6.5 mm)
    assert 5.5 <= lm["floor_passage"]["narrowest_width_mm"] <= 9.0


def test_reversed_up_down_header_is_corrected_from_the_anatomy(volumes, good):
    flipped = read_volume(volumes["reversed_z"], label="3,4,5")
    hdr = flipped.source["volume"]["header"]
    assert "reversed" in hdr["corrected"]
    assert (
        hdr["back_minus_front_height_mm"] > 5
        and good.source["volume"]["header"]["back_minus_front_height_mm"] < -5
    )
    a, b = good.source["landmarks"], flipped.source["landmarks"]
    # the same anatomy up to a shift of the origin: identical vectors between landmarks
    for key in ("target", "other_nostril"):
        np.testing.assert_allclose(
            np.subtract(a[key]["center"], a["nostril"]["center"]),
            np.subtract(b[key]["center"], b["nostril"]["center"]),
            atol=1e-6,
        )
    np.testing.assert_allclose(a["palate_plane"]["normal"], b["palate_plane"]["normal"], atol=1e-9)


def test_wrong_slice_spacing_is_refused_with_a_reason(volumes):
    with pytest.raises(ImportRefused, match=r"slice spacing is probably wrong \(about 1\.[4-7] mm"):
        read_volume(volumes["slice_spacing"], label="3,4,5")


def test_cavity_that_misses_the_pharynx_is_refused_for_its_side(tmp_path):
    lab = ns.label_array()
    y = (np.arange(lab.shape[1]) + 0.5) * ns.SPACING[1]
    right = lab == 3
    right[:, y > 68.0, :] = False  # the right cavity stops 6 mm before the pharynx
    lab[(lab == 3) & ~right] = 0
    path = ns.write_nrrd(tmp_path / "disc.nrrd", lab)
    with pytest.raises(ImportRefused, match=r"right nasal cavity \(label 3\) does not connect.*--side left"):
        read_volume(path, label="3,4,5")


def _cut(lab, value, y_max):
    """``lab`` with label ``value`` stopped at ``y_max`` mm behind the volume's front."""
    y = (np.arange(lab.shape[1]) + 0.5) * ns.SPACING[1]
    cut = (lab == value) & (y[None, :, None] > y_max)
    lab = lab.copy()
    lab[cut] = 0
    return lab


def test_a_cavity_apart_from_the_pharynx_is_imported_from_the_other_side(tmp_path):
    # P098: the right cavity touches neither the left one nor the nasopharynx (1.2 mm of background)
    lab = _cut(ns.label_array(touching=False), 3, 70.0)
    path = ns.write_nrrd(tmp_path / "apart.nrrd", lab)
    with pytest.raises(
        SideRefused,
        match=r"right nasal cavity \(label 3\) does not connect to the "
        r"nasopharynx \(label 5; 4\.[0-9] mm apart.*--side left",
    ) as exc:
        read_volume(path, label="3,4,5")
    assert exc.value.other == "left" and str(exc.value).count("\n") == 0
    left = read_volume(path, label="3,4,5", side="left")
    lm = left.source["volume"]["landmarks"]
    # the floor and the target as for the whole volume (floor at 15 mm, the wall 91 mm behind the tip)
    assert lm["target_behind_tip_mm"] == pytest.approx(91.0, abs=1.5)
    assert abs(lm["palate_slope_deg"]) < 1.0
    notes = left.source["volume"]["septal_leaks"]["notes"]
    assert len(notes) == 1 and "right nasal cavity (label 3)" in notes[0] and "not used" in notes[0]
    assert "other_nostril" not in left.source["landmarks"]


def test_a_pharynx_apart_from_both_cavities_is_refused_with_the_gap(tmp_path):
    # P101: neither cavity label touches the nasopharynx label (1.8 mm); no side, no landmark helps
    lab = _cut(_cut(ns.label_array(touching=True), 3, 72.0), 4, 72.0)
    path = ns.write_nrrd(tmp_path / "pharynx_apart.nrrd", lab)
    for side in ("right", "left"):
        with pytest.raises(
            ImportRefused,
            match=r"nasopharynx \(label 5\) touches neither nasal cavity "
            r"\(label 3 2\.[0-9] mm, label 4 2\.[0-9] mm away.*join the labels",
        ) as exc:
            read_volume(path, label="3,4,5", side=side)
        assert not isinstance(exc.value, SideRefused)


def test_landmarks_given_by_hand_rescue_a_volume_and_replace_those_they_name(tmp_path, monkeypatch, good):
    import swabsim.anatomy.volume_landmarks as vl
    from swabsim.anatomy import volume
    from swabsim.anatomy.importer import import_mesh

    path = ns.write_nrrd(tmp_path / "v.nrrd")
    marks = good.source["landmarks"]
    # the volume's own target moved 2 mm forward (LPS -y) by hand: that one is replaced, the rest kept
    moved = dict(marks["target"], center=list(np.add(marks["target"]["center"], [0.0, -2.0, 0.0])))
    auto = import_mesh(path, name="lm_auto", reader_options={"label": "3,4,5"}, build_fields=False)
    hand = import_mesh(
        path,
        name="lm_hand",
        reader_options={"label": "3,4,5"},
        build_fields=False,
        landmarks={"target": moved},
    )
    a, h = auto.metadata, hand.metadata
    np.testing.assert_allclose(h["nostril"]["center"], a["nostril"]["center"], atol=1e-12)
    np.testing.assert_allclose(h["palate_plane"]["normal"], a["palate_plane"]["normal"], atol=1e-12)
    assert np.linalg.norm(np.subtract(h["target"]["center"], a["target"]["center"])) == pytest.approx(
        2e-3, abs=1e-6
    )

    # the volume's palate cannot be fitted: refused, saying how to give it; given, the import goes on
    def fail(*_a, **_k):
        raise ImportRefused("palate_plane: too few floor points (test); " + vl.landmark_hint("palate_plane"))

    monkeypatch.setattr(volume, "volume_landmarks", fail)
    with pytest.raises(ImportRefused, match=r"pass palate_plane with --landmarks '\{\"palate_plane\""):
        import_mesh(path, name="lm_fail", reader_options={"label": "3,4,5"}, build_fields=False)
    res = import_mesh(
        path,
        name="lm_given",
        reader_options={"label": "3,4,5"},
        build_fields=False,
        landmarks={k: marks[k] for k in ("palate_plane", "septum_plane", "nostril", "target")},
    )
    vrep = res.metadata["source"]["volume"]["landmarks"]
    assert vrep["failed"].startswith("palate_plane:") and "palate_plane" in vrep["given"]
    np.testing.assert_allclose(res.metadata["target"]["center"], a["target"]["center"], atol=1e-9)


def test_the_next_import_removes_staged_files_of_killed_imports(tmp_path):
    import os
    import subprocess
    import time

    from swabsim.anatomy.importer import STAGED_MAX_AGE_S, _host, _staged_prefix, clean_staged

    dead = subprocess.Popen(["true"])
    dead.wait()
    files = {
        "dead": tmp_path / f".staged.{_host()}.{dead.pid}.abc.stl",
        "mine": tmp_path / f"{_staged_prefix()}def.stl",
        "old_form": tmp_path / ".staged.k2j3h4.stl",
        "new_old_form": tmp_path / ".staged.q8w7e6.stl",
        "other_host": tmp_path / ".staged.elsewhere.12.xyz.stl",
    }
    for p in files.values():
        p.write_bytes(b"solid")
    old = time.time() - STAGED_MAX_AGE_S - 60
    os.utime(files["old_form"], (old, old))
    removed = clean_staged(tmp_path)
    assert sorted(removed) == sorted([files["dead"].name, files["old_form"].name])
    assert all(files[k].exists() for k in ("mine", "new_old_form", "other_host"))


def test_population_import_cli_and_report(capsys, tmp_path, volumes):
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _, err = run(capsys, "population", "import", str(empty))
    assert rc == 2 and err.count("\n") == 1 and "holds no label volume" in err and "empty" in err
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("not a volume")
    rc, _, err = run(capsys, "population", "import", str(junk))
    assert rc == 2 and "of other kinds" in err
    folder = tmp_path / "cases"
    folder.mkdir()
    for f in (None, "slice_spacing"):
        (folder / f"C{1 if f is None else 2}_seg.nrrd").write_bytes(volumes[f].read_bytes())
    rc, _, err = run(capsys, "population", "import", str(folder), "--label", "3,4,9", "--workers", "0")
    assert rc == 2 and "no voxel of label 9" in err and "nothing imported" in err
    rc, out, _ = run(capsys, "anatomy", "list", "--json")
    assert not [r for r in json.loads(out)["anatomies"] if r["name"].startswith("pt_")]
    rc, out, err = run(
        capsys,
        "population",
        "import",
        str(folder),
        "--prefix",
        "pt",
        "--workers",
        "0",
        "--no-fields",
        "--json",
    )
    assert rc == 0, err
    res = json.loads(out)
    assert [r["name"] for r in res["imported"]] == ["pt_C1"]
    row = res["imported"][0]
    assert row["file"] == "C1_seg.nrrd" and row["seconds"] > 0 and row["plausible"]
    assert 75.0 < row["nostril_to_target_mm"] < 90.0
    assert [r["file"] for r in res["refused"]] == ["C2_seg.nrrd"]
    assert "slice spacing" in res["refused"][0]["reason"]
    assert res["credit"] == "NasalSeg, Zhang Y. et al. 2024, CC BY 4.0"
    rc, out, _ = run(capsys, "anatomy", "list", "--json")
    names = [r["name"] for r in json.loads(out)["anatomies"]]
    assert "pt_C1" in names and "pt_C2" not in names
    rc, out, _ = run(
        capsys, "population", "report", "--prefix", "pt", "--json", "--plot", str(tmp_path / "p.png")
    )
    rep = json.loads(out)
    assert rep["cases"][0]["nostril_to_target_mm"] == pytest.approx(row["nostril_to_target_mm"])
    assert rep["published"]["swab_length_to_posterior_nasopharyngeal_wall_mm"]["mean"] == 94.0
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    rc, out, _ = run(capsys, "population", "report", "--prefix", "pt", "--csv")
    lines = out.strip().splitlines()
    assert lines[0].startswith("name,file,nostril_to_target_mm") and lines[1].startswith("pt_C1,")
    assert lines[-1] == "# NasalSeg, Zhang Y. et al. 2024, CC BY 4.0"
    rc, _, err = run(capsys, "population", "report", "--prefix", "nobody")
    assert rc == 2 and "no stored anatomy" in err


def test_robust_scores_one_clinical_path_on_several_anatomies(capsys):
    rc, _, err = run(capsys, "robust", "--anatomies", "phantom,nosuch", "--evaluate-only", "--json")
    assert rc == 2 and err.count("\n") == 1 and "anatomies: unknown anatomy 'nosuch'" in err
    rc, out, err = run(
        capsys,
        "robust",
        "--anatomies",
        "phantom,phantom_narrow",
        "--force",
        "0.08",
        "--time-limit",
        "2",
        "--evaluate-only",
        "--pitch",
        "0",
        "--yaw",
        "0",
        "--offset-fraction",
        "0.5",
        "--workers",
        "0",
        "--json",
    )
    assert rc == 0, err
    res = json.loads(out)
    assert res["evaluations"] == 1 and (res["pitch_deg"], res["yaw_deg"], res["offset_fraction"]) == (
        0,
        0,
        0.5,
    )
    rows = {r["anatomy"]: r for r in res["per_anatomy"]}
    assert set(rows) == {"phantom", "phantom_narrow"}
    # the floor line of both phantoms reaches at 0.08 N (docs/studies.md); strain energies of the
    # paper's order for lines in contact
    assert all(r["reached"] and r["success"] and not r["escaped"] for r in rows.values())
    assert res["success_rate"] == 1.0 and (res["successes"], res["n"], res["escaped"]) == (2, 2, 0)
    assert res["wilson_95"] == pytest.approx([0.342, 1.0], abs=1e-3)
    assert 1e-9 < res["mean_strain_energy_J"] < 1e-3
    assert res["mean_strain_energy_J"] == pytest.approx(np.mean([r["objective"] for r in rows.values()]))
    # CVaR at 80 % of two successes: the larger energy
    assert res["cvar_strain_energy_J"] == pytest.approx(max(r["objective"] for r in rows.values()))
    # each case's own line of the path: on its nostril ellipse, 2 mm above its palate plane
    for name, r in rows.items():
        from swabsim.anatomy import get_anatomy

        a = get_anatomy(name)
        assert a.nostril.contains(np.asarray(r["start"]), tol=1e-6)[0]
        pal = a.metadata["palate_plane"]
        height = (np.asarray(r["start"]) - pal["point"]) @ np.asarray(pal["normal"])
        assert height == pytest.approx(2e-3, abs=1e-9)
    assert "credit" not in res  # no NasalSeg case


def test_robust_scores_escapes_as_failures_and_cvar_is_the_worst_share():
    from swabsim.studies.robust import ESCAPED_SCORE, _score, cvar

    ok = {"reached": True, "escaped": False, "success": True, "objective": 1e-5, "final_distance_mm": 1.0}
    through = {**ok, "escaped": True, "success": False}
    short = {**ok, "reached": False, "success": False, "final_distance_mm": 30.0}
    assert _score(ok) == pytest.approx(-5.0)
    assert _score(short) == pytest.approx(3.3)
    assert _score(through) == ESCAPED_SCORE > _score(short) > _score(ok)
    assert cvar([1.0, 2.0, 3.0, 4.0, 5.0]) == 5.0  # the top 20 % of five: one
    assert cvar(list(range(1, 11))) == pytest.approx(9.5)  # of ten: two
    assert cvar([]) is None and cvar([None, 2.0]) == 2.0


def test_the_train_test_split_is_seeded_and_a_training_subset_keeps_the_test_cases():
    from swabsim.studies.robust import RobustError, split_cases

    names = [f"ns_P{i:03d}" for i in range(2, 98)]  # 96 cases, as imported
    train, test, n_train = split_cases(names, 0.3, 0)
    assert (len(train), len(test), n_train) == (67, 29, 67)
    assert sorted(train + test) == names and train == sorted(train) and test == sorted(test)
    assert split_cases(names, 0.3, 0) == (train, test, 67)  # the same seed, the same split
    assert split_cases(names, 0.3, 1)[1] != test
    sub, test2, n2 = split_cases(names, 0.3, 0, train_limit=30)
    assert len(sub) == 30 and set(sub) <= set(train) and test2 == test and n2 == 67
    assert split_cases(names, 0.0, 0, train_limit=100) == (names, [], 96)
    with pytest.raises(RobustError, match="^holdout: needs at least two anatomies"):
        split_cases(names[:1], 0.3, 0)


def test_robust_holds_out_cases_and_scores_the_reference_paths(capsys):
    rc, out, err = run(
        capsys,
        "robust",
        "--anatomies",
        "phantom,phantom_narrow",
        "--force",
        "0.08",
        "--time-limit",
        "1",
        "--max-evaluations",
        "3",
        "--holdout",
        "0.5",
        "--seed",
        "3",
        "--workers",
        "0",
        "--json",
    )
    assert rc == 0, err
    res = json.loads(out)
    held = res["held_out"]
    assert (
        len(res["train"]) == 1
        and held["n"] == 1
        and set(res["train"] + held["anatomies"])
        == {
            "phantom",
            "phantom_narrow",
        }
    )
    assert res["evaluations"] == 3 and res["seed"] == 3
    assert set(held["references"]) == {"clinical_advice", "paper_optimum"}
    ref = held["references"]["paper_optimum"]
    assert (ref["pitch_deg"], ref["yaw_deg"], ref["offset_fraction"]) == (-0.25, 1.63, 0.33)
    assert ref["n"] == 1 and ref["per_anatomy"][0]["anatomy"] == held["anatomies"][0]
    lo, hi = held["wilson_95"]
    assert 0.0 <= lo <= held["success_rate"] <= hi <= 1.0


def test_robust_rounds_batch_the_paths_and_score_them_as_single_runs(capsys):
    common = ["--anatomies", "phantom,phantom_narrow", "--force", "0.08", "--time-limit", "1"]
    common += ["--workers", "0", "--json"]
    rc, out, err = run(
        capsys, "robust", *common, "--method", "rounds", "--rounds", "2", "--max-evaluations", "7"
    )
    assert rc == 0, err
    res = json.loads(out)
    hist = res["history"]
    assert (
        res["method"] == "rounds"
        and res["evaluations"] == 7
        and [h["round"] for h in hist] == [0] * 4 + [1] * 3
    )
    # the first path of round 0 is the start (the floor path), scored as --evaluate-only scores it
    assert hist[0]["theta"] == [0.0, 0.0, 0.5]
    rc, out, err = run(capsys, "robust", *common, "--evaluate-only")
    single = json.loads(out)
    assert hist[0]["score"] == single["score"]  # a batch row has the bits of a single run
    # round 1 searches a box 0.3 times the size around the best of round 0
    best0 = min(hist[:4], key=lambda h: h["score"])["theta"]
    for h in hist[4:]:
        assert (
            abs(h["theta"][0] - best0[0]) <= 0.3 * 40.0 + 1e-9
            and abs(h["theta"][2] - best0[2]) <= 0.3 * 0.9 + 1e-9
        )
    assert res["score"] == min(h["score"] for h in hist)
    # each case's own best of the tried paths: at least as good as the robust path there
    bests = {c["anatomy"]: c for c in res["train_cases"]}
    assert set(bests) == set(res["train"]) and all(c["paths_tried"] == 7 for c in bests.values())
    for r in res["per_anatomy"]:
        assert bests[r["anatomy"]]["best_success"] >= r["success"]
    assert (
        res["train_reachable"] == sum(1 for c in bests.values() if c["paths_succeeded"]) >= res["successes"]
    )
    # seeded: the same design again
    rc, out, _ = run(
        capsys, "robust", *common, "--method", "rounds", "--rounds", "2", "--max-evaluations", "7"
    )
    assert [h["theta"] for h in json.loads(out)["history"]] == [h["theta"] for h in hist]


def test_floor_lines_of_several_cases_at_several_forces(capsys):
    rc, _, err = run(capsys, "population", "floor", "--anatomies", "phantom", "--forces", "0.08,2")
    assert rc == 2 and err.count("\n") == 1 and "forces" in err and "0.001-1 N" in err
    rc, _, err = run(capsys, "population", "floor", "--anatomies", "nosuch_*", "--workers", "0")
    assert rc == 2 and "anatomies: no stored anatomy matches 'nosuch_*'" in err
    rc, out, err = run(
        capsys,
        "population",
        "floor",
        "--anatomies",
        "phantom,phantom_narrow",
        "--forces",
        "0.08,0.2",
        "--time-limit",
        "2",
        "--workers",
        "0",
        "--json",
    )
    assert rc == 0, err
    res = json.loads(out)
    rows = {(r["anatomy"], r["force_N"]): r for r in res["per_case"]}
    assert set(rows) == {(a, f) for a in ("phantom", "phantom_narrow") for f in (0.08, 0.2)}
    # the phantom's floor line clears the swab (docs/anatomy.md): it reaches at both forces, its tip
    # within the target's 2 mm of the line's end (95 mm long)
    for f in (0.08, 0.2):
        r = rows[("phantom", f)]
        assert r["success"] and r["line_mm"] == pytest.approx(95.0, abs=0.5)
        assert r["tip_along_line_mm"] > r["line_mm"] - 3.0
    for b in res["by_force"]:
        sel = [r for r in res["per_case"] if r["force_N"] == b["force_N"]]
        assert b["n"] == 2 and b["successes"] == sum(r["success"] for r in sel)
        assert b["wilson_95"][0] <= b["success_rate"] <= b["wilson_95"][1]
    assert res["tissue"]["law"] == "paper" and "credit" not in res


def test_air_touching_across_a_voxel_edge_gives_a_manifold_surface():
    from skimage.measure import marching_cubes
    from swabsim.anatomy.volume_surface import _fill_diagonal_gaps, _nonmanifold_edges, surface_of_mask

    # a 4 x 4 x 4 block of P018's resampled mask where marching cubes puts four faces on one edge
    block = np.array(
        [
            [[0, 0, 0, 0], [0, 0, 1, 1], [1, 1, 1, 1], [0, 0, 1, 1]],
            [[1, 1, 0, 0], [0, 0, 1, 1], [1, 1, 0, 0], [1, 1, 1, 1]],
            [[0, 0, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0], [1, 1, 0, 0]],
            [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]],
        ],
        bool,
    )
    m = np.pad(block, 2)
    _, faces, _, _ = marching_cubes(np.pad(m, 1).astype(np.float32), 0.5, allow_degenerate=False)
    assert _nonmanifold_edges(faces) > 0
    filled, added = _fill_diagonal_gaps(np.pad(m, 1))
    assert 0 < added <= 8
    _, faces, _, _ = marching_cubes(filled.astype(np.float32), 0.5, allow_degenerate=False)
    assert _nonmanifold_edges(faces) == 0
    _v, f, info = surface_of_mask(m, np.eye(4), face_budget=10**6)
    assert info["filled_diagonal_voxels"] == added and _nonmanifold_edges(f) == 0


NASALSEG = Path(__file__).resolve().parents[3] / "shared" / "anatomy" / "nasalseg"


@pytest.mark.skipif(not (NASALSEG / "P061_seg.nrrd").exists(), reason="the shared NasalSeg cases are absent")
def test_the_clinical_frame_points_from_the_nostril_to_a_given_target():
    # P061: the surface's own front-back estimate is reversed; the volume's target decides
    from swabsim.anatomy.importer import import_mesh

    res = import_mesh(
        NASALSEG / "P061_seg.nrrd", name="ns_P061", reader_options={"label": "3,4,5"}, build_fields=False
    )
    m = res.metadata
    assert m["target"]["center"][0] == pytest.approx(0.0896, abs=2e-3)  # 90 mm behind the nostril
    assert m["nostril"]["normal"][0] > 0.99  # the nostril faces back, into the nose
    assert any(n.startswith("front-back: from the nostril toward the given target") for n in m["notes"])
