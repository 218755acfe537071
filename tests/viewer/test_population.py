"""The Population tab in a real browser: a mesh uploaded through the tab's upload button goes through
the API's import job, appears in the case picker, loads, and starts with the mucosa tissue law (an
imported anatomy); a file that is not importable is refused with the formats named."""

from __future__ import annotations

from pathlib import Path

import pytest

from .conftest import ROOT, assert_scene_drawn, wait_until

pytestmark = pytest.mark.browser

PHANTOM_STL = ROOT / "meshes" / "phantom.stl"


def _upload(tab, path: Path) -> None:
    tab.page.locator("input[type=file]").first.set_input_files(str(path))


def test_import_a_case_and_pick_it(open_tab, tmp_path):
    tab = open_tab()
    s = tab.session
    tab.tab("Population")
    assert s.population.case.options == ("(no imported case)",)
    # not importable: refused in the tab, nothing sent
    bad = tmp_path / "notes.txt"
    bad.write_text("not a mesh")
    tab.enter("New name", "case_a")
    _upload(tab, bad)
    tab.page.get_by_text("Import: 'notes.txt' is not a mesh (stl, obj, ply)").first.wait_for(timeout=60_000)
    assert "import" not in s.jobs
    # the shipped phantom's airway as a user's mesh, in metres
    s.population.units.value = "m"
    _upload(tab, PHANTOM_STL)
    runner = wait_until(lambda: s.jobs.get("import"), 60, what="the import job")
    wait_until(lambda: not runner.running, 400, what="the import")
    wait_until(
        lambda: any(m == "case case_a imported and loaded" for _, m in s.state.messages),
        120,
        what="the imported case loaded",
    )
    assert "case_a" in s.population.case.options and s.population.case.value == "case_a"
    assert "case_a" in s.anatomy_dd.options
    assert s.state.meta["kind"] == "imported" and "/anatomy/mesh" in s.scene
    # an imported anatomy offers the mucosa law first
    assert s.tissue.tissue.options[0] == "mucosa" and s.tissue.tissue.value == "mucosa"
    tab.page.locator(".swabsim-case").wait_for(timeout=30_000)
    tab.page.wait_for_timeout(1000)
    assert_scene_drawn(tab.shot("11_case_imported", docs="viewer_population"))
    # picking another case (here: back to the phantom through the top selector) and the case again
    s.load_anatomy("phantom")
    assert s.tissue.tissue.value == "paper" and s.population.case.value == "(pick a case)"
    tab.tab("Population")
    tab.field("Case").click()
    tab.page.get_by_role("option", name="case_a", exact=True).click()
    wait_until(lambda: s.state.anatomy == "case_a", 60, what="the case picked")
    wait_until(lambda: s.state.messages[-1][1] == "anatomy case_a loaded", 60, what="the case drawn")
    assert s.tissue.tissue.value == "mucosa" and "/anatomy/mesh" in s.scene


NASALSEG_CASE = ROOT.parent / "shared" / "anatomy" / "nasalseg" / "P002_seg.nrrd"


@pytest.mark.skipif(not NASALSEG_CASE.exists(), reason="the shared NasalSeg cases are not on this machine")
def test_a_label_volume_goes_up_with_its_label_set(open_tab):
    tab = open_tab()
    s = tab.session
    tab.tab("Population")
    tab.enter("New name", "ns_p002")
    tab.enter("Label", "3,4,5")
    _upload(tab, NASALSEG_CASE)
    runner = wait_until(lambda: s.jobs.get("import"), 60, what="the import job")
    wait_until(lambda: not runner.running, 600, what="the import")
    if runner.job_id is None:  # refused at the upload
        errors = [m for level, m in s.state.messages if level == "error"]
        if any("format" in m for m in errors):
            pytest.skip(f"this API takes no label volumes yet: {errors[-1]}")
        raise AssertionError(f"the upload was refused: {errors}")
    job = s.api.get(runner.job_id)
    assert job["params"]["label"] == "3,4,5" and job["params"]["format"] == "nrrd"
    if job["state"] == "succeeded":  # listed, loaded, credited
        wait_until(lambda: s.state.anatomy == "ns_p002", 120, what="the case loaded")
        tab.page.get_by_text("NasalSeg, Zhang Y. et al. 2024, CC BY 4.0").first.wait_for(timeout=30_000)
    else:  # the import's one-line reason (which landmark failed) is shown in the tab
        reason = job.get("error") or job.get("message")
        assert reason and any(reason in m for _, m in s.state.messages)


def test_the_robust_view_scores_a_path_on_cases_and_shows_one(open_tab):
    tab = open_tab()
    s = tab.session
    tab.tab("Population")
    tab.enter("Cases", "phantom,phantom_narrow")
    tab.enter("Robust force (N)", "0.08")
    tab.enter("Time per case (s)", "2")
    tab.button("Run the path on the cases").click()
    runner = wait_until(lambda: s.jobs.get("robust"), 60, what="the robust job")
    wait_until(lambda: not runner.running, 400, what="the robust job to finish")
    wait_until(
        lambda: any(m.startswith("robust path: 2/2 cases reached") for _, m in s.state.messages),
        60,
        what="the robust result",
    )
    panel = s.population.robust
    assert panel.summary.content.count("swabsim-robust-case") == 2
    tab.page.locator(".swabsim-robust").wait_for(timeout=30_000)
    # a case with its own line of the path: loaded, drawn, and the tab's path
    assert panel.show.options == ("(pick a case)", "phantom: reached", "phantom_narrow: reached")
    tab.field("Show a case").click()
    tab.page.get_by_role("option", name="phantom_narrow: reached", exact=True).click()
    wait_until(lambda: s.state.anatomy == "phantom_narrow", 60, what="the case loaded")
    wait_until(lambda: "/robust/line" in s.scene, 60, what="the case's line")
    row = panel._rows["phantom_narrow: reached"]
    assert list(s.state.start) == pytest.approx(row["start"], abs=1e-9)
    assert list(s.state.end) == pytest.approx(row["end"], abs=1e-9)
    tab.page.wait_for_timeout(1000)
    assert_scene_drawn(tab.shot("12_robust_case", docs="viewer_robust"))
