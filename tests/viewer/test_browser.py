"""The viewer in a real browser (Debian's chromium, headless, software WebGL) against the real API.

Each test saves screenshots under artifacts/viewer/ and checks that the scene region of the page is
not blank. Clicks on the ellipses are real canvas clicks at the screen coordinates of points inside
the ellipses, projected with the tab's camera (which the viewer sets), so the ray casting runs
through viser's click event and the API's pick endpoint exactly as for a user."""

from __future__ import annotations

import json

import numpy as np
import pytest
from swabsim_viewer import _geometry as geo

from .conftest import assert_scene_drawn, wait_until

pytestmark = pytest.mark.browser


def _in_ellipse(meta: dict, key: str, u: float, v: float) -> np.ndarray:
    e = meta[key]
    return (
        np.asarray(e["center"], float)
        + u * e["semi_axes"][0] * np.asarray(e["axes"][0], float)
        + v * e["semi_axes"][1] * np.asarray(e["axes"][1], float)
    )


def _screen(tab, point_m) -> tuple[float, float]:
    cam = tab.session.client.camera
    # the camera the viewer set, as the browser reports it back
    wait_until(
        lambda: np.allclose(cam.look_at, geo.camera_pose(tab.session.state.meta)[1], atol=1e-3),
        30,
        what="the camera",
    )
    box = tab.page.locator("canvas").first.bounding_box()
    uv = geo.project_to_screen(
        geo.to_scene(point_m)[None], cam.wxyz, cam.position, cam.fov, cam.image_width, cam.image_height
    )[0]
    return box["x"] + uv[0] * box["width"] / cam.image_width, box["y"] + uv[1] * box[
        "height"
    ] / cam.image_height


def _input_value(tab, label: str) -> float:
    return float(tab.field(label).input_value())


def test_page_loads_and_mesh_renders(open_tab):
    tab = open_tab()
    png = tab.shot("01_loaded", docs="viewer_loaded")
    stats = assert_scene_drawn(png)
    assert stats["pink"] > 2000, f"the tissue mesh is not visible: {stats}"
    s = tab.session
    assert s.state.mesh is not None and "/anatomy/mesh" in s.scene
    for name in (
        "/anatomy/nostril/rim",
        "/anatomy/target/rim",
        "/anatomy/palate_plane",
        "/anatomy/septum_plane",
        "/anatomy/grid",
        "/path/line",
        "/path/gizmo_S",
        "/path/gizmo_E",
    ):
        assert name in s.scene, name
    # the clearance of the default path arrives, colour-coded
    tab.page.locator(".swabsim-clearance").wait_for(timeout=30_000)
    assert tab.page.locator(".swabsim-clearance").get_attribute("data-state") in ("clear", "tight", "blocked")
    # toggling the planes hides them
    tab.page.get_by_text("Display").click()
    tab.page.get_by_label("Palate plane", exact=True).uncheck()
    wait_until(lambda: not s.scene["/anatomy/palate_plane"].visible, 30, what="the palate plane hidden")
    # an analytic anatomy has no mesh: a note instead, the ellipses and planes still drawn
    tab.field("Anatomy").click()
    tab.page.get_by_role("option", name="bent_tube", exact=True).click()
    wait_until(lambda: s.state.anatomy == "bent_tube", 30, what="the anatomy switch")
    tab.page.get_by_text("no mesh to draw").wait_for(timeout=20_000)
    assert s.state.mesh is None and "/anatomy/mesh" not in s.scene and "/anatomy/target/rim" in s.scene
    tab.page.wait_for_timeout(800)
    assert_scene_drawn(tab.shot("01b_analytic"), min_fraction=0.005, min_colours=10)


def test_clicks_set_the_points_and_the_clinical_inputs(open_tab):
    tab = open_tab()
    s = tab.session
    pitch0, yaw0 = _input_value(tab, "Pitch (deg)"), _input_value(tab, "Yaw (deg)")
    # nostril: a point inside the ellipse, off the gizmo's arrows
    want_s = _in_ellipse(s.state.meta, "nostril", 0.45, 0.45)
    tab.page.mouse.click(*_screen(tab, want_s))
    wait_until(lambda: np.linalg.norm(s.state.start - want_s) < 0.6e-3, 30, what="S set by the click")
    assert any(m.startswith("S picked") for _, m in s.state.messages)
    wait_until(
        lambda: abs(_input_value(tab, "Entry offset (mm)") - s.state.path["offset_mm"]) < 0.05,
        30,
        what=f"the offset input ({s.state.path['offset_mm']})",
    )
    # target
    want_e = _in_ellipse(s.state.meta, "target", -0.4, 0.4)
    tab.page.mouse.click(*_screen(tab, want_e))
    wait_until(lambda: np.linalg.norm(s.state.end - want_e) < 0.6e-3, 30, what="E set by the click")
    wait_until(
        lambda: abs(_input_value(tab, "Pitch (deg)") - s.state.path["pitch_deg"]) < 0.05,
        30,
        what="pitch input",
    )
    assert abs(_input_value(tab, "Yaw (deg)") - s.state.path["yaw_deg"]) < 0.05
    assert (_input_value(tab, "Pitch (deg)"), _input_value(tab, "Yaw (deg)")) != (pitch0, yaw0)
    # the points lie on the ellipses (projected on the server) and the text inputs follow
    assert geo.ellipse_radius(s.state.meta["nostril"], s.state.start) <= 1.0 + 1e-6
    assert geo.ellipse_radius(s.state.meta["target"], s.state.end) <= 1.0 + 1e-6
    s_text = tab.field("S (mm)").input_value()
    assert np.allclose([float(x) for x in s_text.split(",")], s.state.start * 1e3, atol=0.01)
    # the gizmo's handler: a dragged position off the plane is projected onto the ellipse on release
    off_plane = geo.to_scene(_in_ellipse(s.state.meta, "nostril", -0.3, 0.2) + np.array([0.004, 0.0, 0.0]))
    s.path._drag(("S", off_plane, "end"))
    assert np.allclose(s.state.start, _in_ellipse(s.state.meta, "nostril", -0.3, 0.2), atol=1e-9)
    # typing an angle moves E and keeps S
    start = s.state.start.copy()
    tab.enter("Yaw (deg)", "1.5")
    wait_until(lambda: abs(s.state.path["yaw_deg"] - 1.5) < 1e-6, 20, what="yaw applied")
    assert np.allclose(s.state.start, start)
    tab.page.locator(".swabsim-clearance").wait_for(timeout=30_000)
    assert_scene_drawn(tab.shot("02_picked", docs="viewer_picked"))


def test_run_shows_progress_then_playback_and_plots(open_tab):
    tab = open_tab()
    s = tab.session
    tab.tab("Simulate")
    tab.enter("Time limit (s)", "3")
    tab.button("Run").click()
    # progress while the job runs
    tab.page.locator(".mantine-Progress-root").first.wait_for(state="visible", timeout=30_000)
    tab.shot("03_running")
    wait_until(lambda: s.state.sim is not None, 90, what="the simulation")
    tab.page.get_by_text("strain energy vs time").wait_for(timeout=20_000)
    tab.page.get_by_text("contact force vs time").wait_for(timeout=5_000)
    assert tab.page.locator(".swabsim-summary").is_visible()
    assert "reached" in tab.page.locator(".swabsim-summary").inner_text()
    assert tab.page.locator(".u-wrap canvas, .uplot canvas").count() >= 2  # uPlot charts drawn
    assert "/swab/shaft" in s.scene
    # playback: play, frames advance, pause
    tab.button("Play").click()
    wait_until(lambda: s.state.frame > 3, 20, what="playback to advance")
    tab.button("Pause").click()
    # the click reaches the server later than playwright returns (more so on a loaded machine), and
    # the player may be drawing one last frame: wait for the pause, then one player tick
    wait_until(lambda: s.simulate.playback.play_btn.label == "Play", 20, what="the pause")
    tab.page.wait_for_timeout(200)
    frame = s.state.frame
    tab.page.wait_for_timeout(500)
    assert s.state.frame == frame
    touching = np.flatnonzero(s.state.sim.sample_contact.any(axis=1))
    late = (
        int(touching[-1]) if len(touching) else int(0.85 * (len(s.state.sim.nodes_mm) - 1))
    )  # deep, in contact
    s.simulate.playback.timeline.value = late
    wait_until(lambda: s.state.frame == late, 30, what="the late frame")
    tab.page.wait_for_timeout(800)
    stats = assert_scene_drawn(tab.shot("04_playback", docs="viewer_playback"))
    assert stats["non_background"] > 0
    if len(touching):
        assert s.scene["/swab/contacts"].visible  # the contact points, red


def test_optimise_draws_the_optimum_path(open_tab):
    tab = open_tab()
    s = tab.session
    tab.tab("Optimise")
    tab.enter("Max evaluations", "10")
    tab.enter("Time limit per run (s)", "3")
    assert s.optimise.max_evals.value == 10 and s.optimise.opt_time.value == 3
    tab.button("Optimise").click()
    tab.page.locator(".mantine-Progress-root").first.wait_for(state="visible", timeout=30_000)
    wait_until(lambda: s.state.opt is not None, 120, what="the optimisation")
    tab.button("Use this path").wait_for(timeout=30_000)
    assert "/optimum/line" in s.scene and "/optimum/label" in s.scene
    table = tab.page.locator(".swabsim-optimum").inner_text()
    assert "pitch" in table and "yaw" in table
    assert 5 <= len(s.state.opt.objective) <= 10
    assert_scene_drawn(tab.shot("05_optimum", docs="viewer_optimum"))
    tab.button("Use this path").click()
    wait_until(
        lambda: (
            np.allclose(s.state.start, s.state.opt.start, atol=1e-9)
            and np.allclose(s.state.end, s.state.opt.end, atol=1e-9)
        ),
        20,
        what="the optimum used as the path",
    )
    wait_until(
        lambda: abs(_input_value(tab, "Pitch (deg)") - s.state.opt.summary["pitch_deg"]) < 0.05,
        30,
        what="pitch input",
    )


def test_bad_inputs_are_refused_and_other_tabs_keep_working(open_tab):
    a, b = open_tab(), open_tab()
    assert a.session is not b.session
    start_a, end_a = a.session.state.start.copy(), a.session.state.end.copy()
    # out of range
    a.enter("Pitch (deg)", "120", accepted=False)
    a.page.get_by_text("Pitch: 120 deg is out of range (-89 to 89 deg)").first.wait_for(timeout=30_000)
    wait_until(
        lambda: _input_value(a, "Pitch (deg)") == round(a.session.state.path["pitch_deg"], 3),
        30,
        what="the pitch input restored",
    )
    # NaN in a coordinate
    a.enter("S (mm)", "nan, 0, 0", accepted=False)
    a.page.get_by_text("S x: NaN is not a number").first.wait_for(timeout=30_000)
    # a line off the ellipses: the API's 422 message is shown
    a.enter("S (mm)", "30, 0, 0", accepted=False)
    a.page.get_by_text("must lie on the nostril ellipse").first.wait_for(timeout=30_000)
    a.tab("Simulate")
    default_tl = a.session.limits.default("simulate.time_limit")  # the API's default (7 s)
    a.enter("Time limit (s)", "600", accepted=False)
    a.page.get_by_text("Time limit: 600 s is out of range (").first.wait_for(timeout=30_000)
    wait_until(
        lambda: (
            a.session.simulate.time_limit.value == default_tl
            and _input_value(a, "Time limit (s)") == default_tl
        ),
        30,
        what="the time limit restored",
    )
    assert np.allclose(a.session.state.start, start_a) and np.allclose(a.session.state.end, end_a)
    assert any(level == "error" for level, _ in a.session.state.messages)
    a.shot("06_refused", docs="viewer_refused")
    # the other tab is unaffected and still works
    assert not any(level == "error" for level, _ in b.session.state.messages)
    b.enter("Yaw (deg)", "2")
    wait_until(lambda: abs(b.session.state.path["yaw_deg"] - 2.0) < 1e-6, 20, what="tab B's yaw")
    b.page.get_by_text("path set from pitch").first.wait_for(timeout=30_000)
    assert np.allclose(a.session.state.end, end_a), "tab A's state changed with tab B's input"
    assert_scene_drawn(b.shot("07_other_tab"))


def test_studies_and_exports(open_tab, tmp_path):
    tab = open_tab()
    s = tab.session
    tab.tab("Simulate")
    tab.enter("Time limit (s)", "2")
    tab.button("Run").click()
    wait_until(lambda: s.state.sim is not None, 90, what="the simulation")
    tab.tab("Studies")
    tab.enter("Grid (per axis)", "2")
    tab.enter("Time limit per insertion (s)", "1.2")
    tab.enter("Samples", "6")
    tab.enter("Samples", "8", nth=1)
    tab.enter("Bins", "3")
    tab.enter("Force bounds (N)", "0.1, 0.2")
    # each value was on the server before the next was typed, so none was dropped on the way
    assert (
        s.studies.pert_grid.value,
        s.studies.study_time.value,
        s.studies.sweep_samples.value,
        s.studies.spans_samples.value,
        s.studies.sweep_bins.value,
        s.studies.spans_thresholds.value,
    ) == (2, 1.2, 6, 8, 3, "0.1, 0.2")
    tab.button("Run perturbation around the path").click()
    wait_until(
        lambda: "perturb" in s.state.studies and len(s.studies.pert_panels) == 3, 120, what="the perturbation"
    )
    tab.button("Run sweep").click()
    wait_until(lambda: "sweep" in s.state.studies and len(s.studies.sweep_panels) >= 2, 120, what="the sweep")
    tab.button("Run spans").click()
    wait_until(lambda: "spans" in s.state.studies, 120, what="the spans")
    # (the Simulate tab's grasp force plot is plotly too, hidden in its tab)
    tab.page.locator(".js-plotly-plot >> visible=true").first.wait_for(timeout=20_000)
    assert tab.page.locator(".js-plotly-plot >> visible=true").count() >= 5  # 3 contours, success, box plot
    tab.page.wait_for_timeout(1000)
    assert_scene_drawn(tab.shot("08_studies", docs="viewer_studies"))
    # exports
    tab.tab("Export")
    with tab.page.expect_download() as dl:
        tab.button("Trajectory (JSON)").click()
    path = tmp_path / "trajectory.json"
    dl.value.save_as(path)
    doc = json.loads(path.read_text())
    assert doc["schema"] == "swabsim.trajectory/1"
    assert np.isclose(np.linalg.norm(doc["direction"]), 1.0)
    assert doc["force_N"] == pytest.approx(s.state.sim.summary["force_N"])
    assert len(doc["predicted"]["contact_force_N"]) == len(doc["predicted"]["t_s"]) > 10
    assert doc["controller"]["kind"] == "constant-force" and doc["source"]["job_id"] == s.state.sim.job_id
    assert len(doc["grasp"]["predicted_force_N"]) == len(doc["grasp"]["t_s"])
    with tab.page.expect_download() as dl:
        tab.button("Playback recording (.viser)").click()
    rec = tmp_path / "playback.viser"
    dl.value.save_as(rec)
    assert rec.stat().st_size > 10_000
    tab.button("Figures (PNG)").click()
    wait_until(
        lambda: (
            "simulation_history.png" in s.state.last_export
            and "perturb_contour_translate.png" in s.state.last_export
        ),
        30,
        what="the figures",
    )


def test_tissue_controls_go_into_every_job_and_an_escape_is_drawn(open_tab, api_url):
    from swabsim.client import Client

    tab = open_tab()
    s = tab.session
    # the force goes to 1 N now (it stopped at 0.2 N)
    assert s.simulate.force.max == pytest.approx(1.0) and s.simulate.force.min == pytest.approx(0.001)
    # the inputs start at the API's defaults (GET /api/v1/kinds): the engine's 7 s, the 1 mm swab
    if s.limits.source == "api":
        assert s.simulate.time_limit.value == s.limits.default("simulate.time_limit") == 7.0
        assert s.tissue.inputs["swab_radius"].value == "1" and s.tissue.inputs["friction"].value == ""
    # the shipped phantom offers the paper's law first
    tab.tab("Tissue")
    assert s.tissue.tissue.options[0] == "paper" and s.tissue.tissue.value == "paper"
    tab.enter("Mucosa modulus (kPa)", "-5", accepted=False)
    tab.page.get_by_text("Mucosa modulus: -5 kPa is out of range (above 0").first.wait_for(timeout=30_000)
    wait_until(lambda: s.tissue.inputs["mucosa_modulus"].value == "", 30, what="the modulus restored")
    tab.enter("Friction", "0.3")
    tab.enter("Swab radius (mm)", "0.9")
    tab.shot("09_tissue", docs="viewer_tissue")
    sent = s.job_params("simulate", 1.0)
    assert sent["friction"] == pytest.approx(0.3) and sent["swab_radius"] == pytest.approx(0.9e-3)
    if s.limits.accepts("simulate", "tissue"):  # an API that takes the tissue fields gets all of them
        assert sent["tissue"] == "paper" and sent["mucosa_modulus"] is None
        assert set(s.job_params("sweep", 1.0)) >= {"tissue", "friction", "swab_radius", "swab_modulus"}
    else:  # an older one: only what was set, so that it names the field it refuses
        assert "tissue" not in sent and "mucosa_modulus" not in sent
    tab.tab("Simulate")
    tab.enter("Time limit (s)", "0.3")
    tab.button("Run").click()
    runner = wait_until(lambda: s.jobs.get("simulate"), 30, what="the simulate job")
    assert runner.params["friction"] == pytest.approx(0.3) and runner.params["swab_radius"] == pytest.approx(
        9e-4
    )
    if s.limits.accepts("simulate", "friction"):
        wait_until(lambda: s.state.sim is not None, 120, what="the simulation with the tissue fields")
        assert s.api.get(runner.job_id)["params"]["friction"] == pytest.approx(0.3)
    else:
        tab.page.get_by_text("simulate refused").first.wait_for(timeout=60_000)
        assert any("friction" in m for level, m in s.state.messages if level == "error")
    # an escaped run (the result of a real short simulation, with the escape keys recorded on top
    # where this API does not return them yet): marked in the results and drawn red, labelled
    with Client(api_url, timeout=120) as c:
        job = c.submit(
            "simulate",
            anatomy="phantom",
            start=list(s.state.start),
            end=list(s.state.end),
            force=0.05,
            time_limit=0.3,
        )
        assert c.wait(job, poll=1.0)["state"] == "succeeded"
        live = c.result(job)
    escape = {
        "escaped": True,
        "max_compression_mm": 2.4,
        "escape_reason": "node 31 went through the support 62 mm in (0.8 mm past the wall)",
    }
    recorded = {**live, **escape}
    real_result = s.api.result
    s.api.result = lambda job_id: recorded if job_id == job else real_result(job_id)
    try:
        s.simulate.show(job)
    finally:
        s.api.result = real_result
    tab.page.locator(".swabsim-summary[data-escaped='true']").wait_for(timeout=30_000)
    assert "went through the support" in tab.page.locator(".swabsim-escaped").inner_text()
    assert "/swab/escaped" in s.scene
    assert np.all(s.scene["/swab/shaft"].colors == np.array([220, 0, 0], np.uint8))
    assert any("ESCAPED" in m for _, m in s.state.messages)
    tab.page.wait_for_timeout(800)
    assert_scene_drawn(tab.shot("10_escaped", docs="viewer_escaped"))
    # a run that did not escape clears the mark
    s.simulate.show(job)
    assert ("/swab/escaped" in s.scene) == bool(live.get("escaped"))
    assert ("data-escaped" in s.simulate.summary.content) == bool(live.get("escaped"))
    if "max_compression_mm" in live:  # an API with the engine's new keys: shown from the live result
        assert f"{live['max_compression_mm']:.3f} mm" in s.simulate.summary.content


def test_controller_goes_into_every_job_and_the_grasp_force_is_drawn(open_tab):
    """The Controller tab: velocity at 80 mm/s with an abort force, sent with every job; the run's
    grasp force against depth is drawn beside the strain energy, and the summary names the controller."""
    tab = open_tab()
    s = tab.session
    tab.tab("Controller")
    assert s.controller.kind.value == "constant-force"
    s.controller.kind.value = "velocity"
    tab.enter("Speed (mm/s)", "80")
    tab.enter("Abort force (N)", "0.9")
    tab.enter("Dwell after arrival (s)", "0.2")
    sent = s.job_params("sweep", 1.0)
    assert sent["controller"] == "velocity" and sent["speed"] == pytest.approx(0.08)
    assert sent["abort_force"] == pytest.approx(0.9) and sent["admittance"] == [0.5, 10.0, 20.0]
    wait_until(lambda: "velocity" in s.controller.note.content, 10, what="the controller note")
    tab.page.wait_for_timeout(500)
    tab.shot("11_controller", docs="viewer_controller")
    tab.enter("Abort force (N)", "-1", accepted=False)
    tab.page.get_by_text("Abort force: -1 N is out of range (above 0").first.wait_for(timeout=30_000)
    wait_until(lambda: s.controller.inputs["abort_force"].value == "0.9", 30, what="the abort force restored")
    tab.tab("Simulate")
    tab.enter("Time limit (s)", "3")
    tab.button("Run").click()
    wait_until(lambda: s.state.sim is not None, 120, what="the simulation with the velocity controller")
    runner = s.jobs["simulate"]
    assert runner.params["controller"] == "velocity" and runner.params["dwell"] == pytest.approx(0.2)
    tab.page.get_by_text("grasp force vs depth").first.wait_for(timeout=30_000)
    summary = tab.page.locator(".swabsim-summary").inner_text()
    assert "velocity" in summary and "max grasp force" in summary
    assert s.state.sim.summary["controller"]["kind"] == "velocity"
    plot = tab.page.locator(".js-plotly-plot >> visible=true").first
    plot.evaluate("e => e.scrollIntoView({block: 'end'})")
    tab.page.wait_for_timeout(800)
    tab.shot("12_grasp_force", docs="viewer_grasp_force")
