"""The viewer's pure parts without a browser: validation messages, geometry, exports, the entry point."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from swabsim_viewer import _geometry as geo
from swabsim_viewer._export import trajectory_json
from swabsim_viewer._validate import InputError, checked, parse_list, parse_vec3_mm


@pytest.mark.parametrize(
    "name, label, value, message",
    [
        ("force", "Force", 5.0, "Force: 5 N is out of range (0.001 to 1 N)"),
        ("force", "Force", float("nan"), "Force: NaN is not a number (allowed 0.001 to 1 N)"),
        ("force", "Force", math.inf, "Force: infinity is out of range (0.001 to 1 N)"),
        ("pitch", "Pitch", -90.0, "Pitch: -90 deg is out of range (-89 to 89 deg)"),
        ("max_evaluations", "Max evaluations", 5.5, "Max evaluations: 5.5 is out of range (10 to 5000)"),
        ("starts", "Starts", 2.5, "Starts: 2.5 is not a whole number"),
        ("time_limit", "Time limit", "abc", "Time limit: 'abc' is not a number"),
    ],
)
def test_refusals_name_the_input_and_the_range(name, label, value, message):
    with pytest.raises(InputError) as exc:
        checked(name, label, value)
    assert str(exc.value) == message


def test_accepted_values_come_back_clean():
    assert checked("force", "Force", "0.05") == 0.05
    assert checked("grid", "Grid", 5.0) == 5 and isinstance(checked("grid", "Grid", 5.0), int)
    assert parse_vec3_mm("S", "1.5, 0 -2") == (0.0015, 0.0, -0.002)
    assert parse_list("Force bounds", "0.015, 0.025", 0.001, 1.0, "N") == [0.015, 0.025]
    for bad, msg in [
        ("nan, 0, 0", "S x: NaN is not a number"),
        ("1, 2", "give three coordinates"),
        ("0, inf, 0", "S y: infinity"),
        ("0, 0, 5000", "S z: 5000 mm is out of range"),
    ]:
        with pytest.raises(InputError, match=msg):
            parse_vec3_mm("S", bad)


ELLIPSE = {
    "center": [0.01, 0.0, 0.0],
    "normal": [1.0, 0.0, 0.0],
    "axes": [[0, 0, 1], [0, 1, 0]],
    "semi_axes": [0.007, 0.0045],
}


def test_ellipse_geometry():
    rim = geo.ellipse_outline(ELLIPSE, 32)
    assert rim.shape == (32, 3)
    assert np.allclose([geo.ellipse_radius(ELLIPSE, p) for p in rim], 1.0)
    v, f = geo.ellipse_disk(ELLIPSE, 16)
    assert v.shape == (17, 3) and f.shape == (16, 3) and f.max() == 16
    assert geo.ellipse_radius(ELLIPSE, [0.05, 0.0, 0.0035]) == pytest.approx(0.5)  # off-plane: projected


def test_curvature_of_a_circle_and_strain():
    r = 0.02
    t = np.linspace(0, np.pi / 2, 60)
    arc = np.stack([r * np.cos(t), r * np.sin(t), 0 * t], axis=1)
    k = geo.curvature(arc)
    assert np.allclose(k, 1 / r, rtol=1e-3)
    assert np.allclose(geo.bending_strain(arc), geo.SHAFT_RADIUS_M / r, rtol=1e-3)
    assert np.allclose(geo.curvature(np.stack([t, 0 * t, 0 * t], axis=1)), 0.0)
    cols = geo.colormap(np.array([0.0, 0.5, 1.0, 2.0]), 1.0)
    assert cols.dtype == np.uint8 and (cols[2] == cols[3]).all() and not (cols[0] == cols[2]).all()
    assert geo.clearance_colour(1e-3) == geo.CLEAR_GREEN and geo.clearance_colour(-1e-4) == geo.CLEAR_RED
    assert geo.clearance_colour(1e-4) == geo.CLEAR_AMBER and geo.clearance_colour(None) == (150, 150, 150)


def test_projection_matches_a_pinhole_camera():
    # camera at the origin looking down +x (OpenCV: z forward, y down): R columns = camera axes in world
    rot = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # x_cam = -y_w, y_cam = -z_w, z_cam = x_w
    w = math.sqrt(1 + np.trace(rot)) / 2
    q = (
        w,
        (rot[2, 1] - rot[1, 2]) / (4 * w),
        (rot[0, 2] - rot[2, 0]) / (4 * w),
        (rot[1, 0] - rot[0, 1]) / (4 * w),
    )
    uv = geo.project_to_screen(
        [[10, 0, 0], [10, -1, 0], [10, 0, 1]], q, (0, 0, 0), math.radians(90), 200, 100
    )
    assert np.allclose(uv[0], (100, 50))
    assert np.allclose(uv[1], (105, 50))  # -y world is +x on screen (right)
    assert np.allclose(uv[2], (100, 45))  # +z world is up on screen


def test_camera_pose_sees_both_ellipses_from_their_front():
    meta = {
        "nostril": {"center": [0, 0, 0], "normal": [1, 0, 0]},
        "target": {"center": [0.095, 0, 0], "normal": [-1, 0, 0]},
        "palate_plane": {"normal": [0, 0, 1]},
    }
    pos, look, up = geo.camera_pose(meta)
    assert np.allclose(look, [47.5, 0, 0]) and np.allclose(up, [0, 0, 1])
    assert pos[0] < 0 and pos[2] > 0  # anterior and above: in front of both ellipses' planes


def test_trajectory_json_for_a_robot_controller():
    """The viewer exports the simulate job's own trajectory document with its job id and the clinical
    description it resolved for the line."""
    from swabsim.studies.trajectory import robot_trajectory

    summary = {
        "start": [0, 0, 0],
        "end": [0.09, 0.0, 0.0045],
        "force_N": 0.05,
        "reached": True,
        "time_to_reach_s": 1.2,
        "max_contact_force_N": 0.07,
        "field": "grid",
        "nodes": 31,
    }
    trace = {"t": [0.0, 0.01, 0.02], "contact_force": [0.0, 0.01, 0.02], "energy": [0, 1e-6, 2e-6]}
    served = json.dumps(robot_trajectory(summary, trace, anatomy="phantom", frame="clinical")).encode()
    doc = json.loads(trajectory_json(served, {"pitch_deg": 2.86, "yaw_deg": 0.0, "offset_mm": 4.5}, "abc"))
    assert doc["schema"] == "swabsim.trajectory/1" and doc["units"]["force"] == "N"
    assert np.isclose(np.linalg.norm(doc["direction"]), 1.0)
    assert doc["insertion_length_m"] == pytest.approx(math.hypot(0.09, 0.0045))
    assert doc["predicted"]["contact_force_N"] == [0.0, 0.01, 0.02]
    assert doc["clinical"]["pitch_deg"] == 2.86 and doc["source"]["job_id"] == "abc"
    assert doc["controller"]["kind"] == "constant-force" and doc["grasp"]["commanded"]["velocity_m_s"] is None
    with pytest.raises(ValueError, match="^trajectory"):
        trajectory_json(b'{"schema": "other"}')


def test_entry_point_help():
    out = subprocess.run(
        [sys.executable, "-m", "swabsim_viewer", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0
    assert "--api" in out.stdout and "--port" in out.stdout


def test_decimate_keeps_the_shape_with_fewer_faces():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5, radius=0.01)  # 20480 faces
    v, f = geo.decimate(m.vertices, m.faces, max_faces=3000)
    assert len(f) <= 3000 and len(f) > 500
    assert f.max() < len(v)
    r = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(r - 0.01) < 0.0006)  # vertices stay on the sphere (cluster means)
    _, same_f = geo.decimate(m.vertices, m.faces, max_faces=10**6)
    assert same_f.shape == m.faces.shape


# the shape of GET /api/v1/kinds (recorded from the params helper's route; two kinds, abridged)
KINDS_DOC = {
    "kinds": [
        {
            "name": "simulate",
            "defaults": {"time_limit": 7.0, "tissue": "paper", "friction": None, "swab_radius": 0.001},
            "limits": {
                "force": {"unit": "N", "ge": 0.001, "le": 1.0},
                "time_limit": {"unit": "s", "gt": 0.0, "le": 60.0},
                "friction": {"ge": 0.0, "le": 10.0},
                "swab_radius": {"unit": "m", "gt": 0.0, "le": 0.005},
                "tissue": {"choices": ["paper", "mucosa"]},
            },
            "params_schema": {
                "properties": {
                    "force": {"type": "number"},
                    "time_limit": {"type": "number"},
                    "tissue": {"enum": ["paper", "mucosa"]},
                    "friction": {"anyOf": [{"type": "number", "minimum": 0.0}, {"type": "null"}]},
                    "swab_radius": {"type": "number"},
                }
            },
        },
        {
            "name": "optimize",
            "defaults": {"force": 0.08, "time_limit": 6.5, "max_evaluations": 300},
            "limits": {"max_evaluations": {"ge": 10, "le": 4000}},
            "params_schema": {"properties": {"max_evaluations": {"type": "integer"}}},
        },
    ]
}


def test_limits_and_defaults_come_from_the_kinds_document():
    from swabsim_viewer._limits import QUICK_LOOK, Limits

    lim = Limits.from_kinds(KINDS_DOC)
    assert lim.source == "api"
    assert (lim["force"].low, lim["force"].high, lim["force"].open_low) == (0.001, 1.0, False)
    assert (lim["time_limit"].low, lim["time_limit"].high, lim["time_limit"].open_low) == (0.0, 60.0, True)
    assert lim["max_evaluations"].high == 4000 and lim["max_evaluations"].integer
    # SI from the API, shown in mm
    assert lim["swab_radius"].shown == (0.0, 5.0) and lim["swab_radius"].unit == "mm"
    assert lim.default("simulate.time_limit") == 7.0 and lim.default("optimize.time_limit") == 6.5
    assert lim.default("simulate.force") == 0.08 and lim.default("swab_radius") == 0.001
    # the quick-look study sizes are the viewer's, not the CLI's 300 evaluations
    assert lim.default("optimize.max_evaluations") == QUICK_LOOK["optimize.max_evaluations"]
    assert lim.accepts("simulate", "friction") is True and lim.accepts("optimize", "friction") is False
    assert lim.accepts("sweep", "friction") is None  # a kind the document does not list
    with pytest.raises(InputError, match=r"Time limit: 0 s is out of range \(above 0 to 60 s\)"):
        checked("time_limit", "Time limit", 0, lim)
    with pytest.raises(InputError, match=r"Swab radius: 6 mm is out of range \(above 0 to 5 mm\)"):
        checked("swab_radius", "Swab radius", "6", lim)


def test_an_api_without_kinds_gets_the_fallback_limits():
    import httpx
    from swabsim.client import Client
    from swabsim_viewer._limits import FALLBACK, Limits

    def answer(request: httpx.Request) -> httpx.Response:
        return httpx.Response(404, json={"detail": "Not Found"})

    with Client("http://older", transport=httpx.MockTransport(answer)) as c:
        lim = Limits.from_api(c)
    assert lim.source == "fallback" and lim["force"] == FALLBACK["force"]
    assert lim.accepts("simulate", "tissue") is None


def test_mucosa_is_offered_first_on_imported_anatomies():
    from swabsim_viewer._tissue import tissue_choices

    assert tissue_choices({"kind": "phantom"}) == ("paper", "mucosa")
    assert tissue_choices({"kind": "analytic"}) == ("paper", "mucosa")
    assert tissue_choices({"kind": "imported"}) == ("mucosa", "paper")
    assert tissue_choices({}) == ("mucosa", "paper")  # unknown: not a shipped one


def test_summary_shows_escape_and_compression_and_tolerates_older_servers():
    from swabsim_viewer._simulate import _summary_html

    old = {"reached": True, "time_to_reach_s": 1.2, "mean_strain_energy_J": 1e-6, "objective": 2.0}
    text = _summary_html(old)  # an older server: none of the new keys, no crash, no empty rows
    assert "escaped" not in text and "compression" not in text and "reached" in text
    new = {
        **old,
        "reached": False,
        "max_compression_mm": 0.412,
        "escaped": True,
        "escape_reason": "node 31 went through the support at 62 mm (0.8 mm past the wall)",
    }
    text = _summary_html(new)
    assert "data-escaped='true'" in text and "swabsim-escaped" in text
    assert "node 31 went through the support at 62 mm" in text and "0.412 mm" in text
    assert text.index("escaped") < text.index("reached")  # the escape is the first row
    assert "data-escaped" not in _summary_html({**new, "escaped": False, "escape_reason": None})
    # the tissue and swab a job records (GET /jobs/{id}/result), in one short line each
    recorded = {
        **old,
        "tissue": {"law": "mucosa", "friction": 0.213, "mucosa_modulus": None, "mucosa_thickness": 1e-3},
        "swab": {"radius": 0.0009, "youngs_modulus": 3e9, "length": 0.15, "nodes": 31},
    }
    text = _summary_html(recorded)
    assert "mucosa, friction 0.213, E_m from the anatomy&#x27;s map, h 1 mm" in text
    assert "r 0.9 mm, E 3 GPa" in text and "{" not in text


def test_upload_formats_and_the_label_field_of_an_import():
    import httpx
    from swabsim.client import Client
    from swabsim_viewer._population import upload_format

    assert upload_format("P002_seg.nrrd") == "nrrd" and upload_format("CASE.NII.GZ") == "nii.gz"
    assert upload_format("a.nii") == "nii" and upload_format("airway.stl") == "stl"
    with pytest.raises(InputError, match=r"Import: 'notes.txt' is not a mesh \(stl, obj, ply\)"):
        upload_format("notes.txt")
    seen = []

    def answer(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(202, json={"id": "job1"})

    with Client("http://api", transport=httpx.MockTransport(answer)) as c:
        assert c.upload_anatomy(b"NRRD0004", "ns1", format="nrrd", units=None, label="3,4,5") == "job1"
        c.upload_anatomy(b"solid", "m1", format="stl")
    q = dict(seen[0].url.params)
    assert q == {"name": "ns1", "format": "nrrd", "scale": "1.0", "label": "3,4,5"}  # no units: guessed
    assert seen[0].content == b"NRRD0004" and "label" not in dict(seen[1].url.params)
    assert dict(seen[1].url.params)["units"] == "mm"


def test_the_robust_view_checks_its_inputs_and_shows_each_case():
    from swabsim_viewer._robust import outcome, robust_body, summary_html

    body = robust_body("ns_P002, ns_*", 0.3, 1.5, -2, 0.4, False, 40, 0.3, 7)
    assert body == {
        "anatomies": "ns_P002,ns_*",
        "force": 0.3,
        "pitch_deg": 1.5,
        "yaw_deg": -2.0,
        "offset_fraction": 0.4,
        "evaluate_only": True,
    }
    opt = robust_body("a,b", 0.6, 0, 0, 0.5, True, 30, 0.3, 7)
    assert opt["evaluate_only"] is False and (opt["max_evaluations"], opt["holdout"], opt["seed"]) == (
        30,
        0.3,
        7,
    )
    for args, message in (
        (("a;b", 0.3, 0, 0, 0.5, False, 40, 0, 0), r"Cases: 'a;b' must be a comma list"),
        (("a", 0.3, 25, 0, 0.5, False, 40, 0, 0), r"Pitch: 25 deg is out of range \(-20 to 20 deg\)"),
        (("a", 0.3, 0, 0, 1.5, False, 40, 0, 0), r"Entry offset: 1.5 is out of range \(0 to 1\)"),
        (("a", 0.3, 0, 0, 0.5, True, 40, 0.95, 0), r"Hold out: 0.95 is out of range \(0 to 0.9\)"),
    ):
        with pytest.raises(InputError, match=message):
            robust_body(*args)
    assert [
        outcome(r) for r in ({"reached": True, "escaped": True}, {"success": True}, {"reached": False})
    ] == [
        "escaped",
        "reached",
        "stopped",
    ]
    case = {
        "anatomy": "ns_P002",
        "success": True,
        "reached": True,
        "escaped": False,
        "final_distance_mm": 1.2,
    }
    s = {
        "pitch_deg": 0.5,
        "yaw_deg": 1.0,
        "offset_fraction": 0.5,
        "force_N": 0.6,
        "success_rate": 0.5,
        "successes": 1,
        "n": 2,
        "wilson_95": [0.09, 0.91],
        "mean_strain_energy_J": 2.2e-4,
        "cvar_strain_energy_J": 2.2e-4,
        "evaluations": 12,
        "per_anatomy": [
            {**case, "mean_strain_energy_J": 2.2e-4, "max_contact_force_N": 2.5},
            {**case, "anatomy": "ns_P005", "success": False, "escaped": True, "max_contact_force_N": 30.0},
        ],
        "held_out": {
            "success_rate": 1.0,
            "successes": 1,
            "n": 1,
            "wilson_95": [0.21, 1.0],
            "per_anatomy": [{**case, "anatomy": "ns_P004"}],
            "references": {
                "clinical_advice": {
                    "pitch_deg": 0,
                    "yaw_deg": 5,
                    "offset_fraction": 0.5,
                    "success_rate": 0.0,
                    "successes": 0,
                    "n": 1,
                    "wilson_95": [0.0, 0.79],
                }
            },
        },
        "credit": "NasalSeg, Zhang Y. et al. 2024, CC BY 4.0",
    }
    text = summary_html(s)
    assert "1/2 (50 %, Wilson 95 % 0.09-0.91)" in text and "<b>1/1 (100 %" in text
    assert "clinical advice (pitch 0, yaw 5, entry 0.5)</td><td>0/1" in text
    assert text.count("swabsim-robust-case") == 3 and ">escaped<" in text and "30.00 N" in text
    assert "CVaR 80 %: 0.00022 J" in text and "Data: NasalSeg, Zhang Y. et al. 2024, CC BY 4.0" in text


def test_summary_and_plots_show_the_controller_and_the_grasp_force():
    from swabsim_viewer._plots import force_depth_figure, force_depth_png
    from swabsim_viewer._simulate import _summary_html

    s = {
        "reached": True,
        "time_to_reach_s": 0.02,
        "controller": {"kind": "velocity", "speed": 0.05},
        "max_grasp_force_N": 0.31,
        "aborted": True,
        "abort_time_s": 0.03,
        "abort_reason": "the axial force at the grasp exceeded the abort force",
        "arrival_detected_s": None,
    }
    text = _summary_html(s)
    assert "velocity" in text and "0.3100 N" in text and "swabsim-aborted" in text and "at 0.030 s" in text
    assert "arrival detected</td><td>no" in text
    t = [0.0, 0.01, 0.02, 0.03]
    fd = [[0.0, 0.0], [0.001, 0.01], [0.0015, 0.2], [0.0016, 0.31]]
    fig = force_depth_figure(t, fd, s)
    assert list(fig.data[0].x) == [0.0, 1.0, 1.5, 1.6] and fig.data[0].y[-1] == 0.31
    assert {d.text[0] for d in fig.data[1:]} == {"arrival", "abort"}  # no detection to mark
    assert force_depth_png(t, fd, s).startswith(b"\x89PNG")
