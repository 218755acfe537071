"""``/api/v1/anatomies`` and ``/api/v1/paths``: list, metadata, mesh, ray picking, clearance,
path resolution in both forms."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh
from swabsim.anatomy import clearance, get_anatomy, list_anatomies


def test_list_and_metadata(api_sqlite):
    items = api_sqlite.get("/api/v1/anatomies").json()
    assert [a["name"] for a in items] == list_anatomies()
    bent = next(a for a in items if a["name"] == "bent_tube")
    assert bent["kind"] == "analytic" and bent["has_mesh"] is False
    meta = api_sqlite.get("/api/v1/anatomies/bent_tube").json()
    assert meta["nostril"] == get_anatomy("bent_tube").metadata["nostril"]
    assert meta["units"] == "m" and "analytic" in meta["fields"]
    r = api_sqlite.get("/api/v1/anatomies/atlantis")
    assert r.status_code == 404 and "known" in r.json()["detail"]


def test_mesh(api_sqlite):
    r = api_sqlite.get("/api/v1/anatomies/bent_tube/mesh")
    assert r.status_code == 404 and "no mesh" in r.json()["detail"]
    assert api_sqlite.get("/api/v1/anatomies/bent_tube/mesh", params={"format": "obj"}).status_code == 422
    name = "phantom"  # shipped with its mesh
    stl = api_sqlite.get(f"/api/v1/anatomies/{name}/mesh", params={"format": "stl"})
    assert stl.status_code == 200 and stl.headers["content-type"] == "model/stl"
    glb = api_sqlite.get(f"/api/v1/anatomies/{name}/mesh", params={"format": "glb"})
    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
    a = trimesh.load(io.BytesIO(stl.content), file_type="stl")
    b = trimesh.load(io.BytesIO(glb.content), file_type="glb", force="mesh")
    assert len(a.faces) == len(b.faces)


def test_pick(api_sqlite):
    e = get_anatomy("bent_tube").nostril
    url = "/api/v1/anatomies/bent_tube/pick"
    # nostril plane x = 0, normal +x; a ray from outside along +x
    r = api_sqlite.post(
        url, json={"origin": [-0.01, 0.001, 0.0005], "direction": [2.0, 0.0, 0.0], "ellipse": "nostril"}
    )
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["inside"] is True and out["distance"] == pytest.approx(0.005)
    np.testing.assert_allclose(out["point"], [0.0, 0.001, 0.0005], atol=1e-12)
    np.testing.assert_allclose(e.point(out["uv"]), out["point"], atol=1e-12)
    # a hit outside the ellipse is projected onto its rim
    r = api_sqlite.post(
        url, json={"origin": [-0.01, 0.01, 0.0], "direction": [1.0, 0.0, 0.0], "ellipse": "nostril"}
    )
    out = r.json()
    assert out["inside"] is False and np.hypot(*out["uv"]) == pytest.approx(1.0)
    np.testing.assert_allclose(out["hit"], [0.0, 0.01, 0.0], atol=1e-12)
    assert np.linalg.norm(out["point"]) == pytest.approx(2.5e-3)
    for bad, field in (
        ({"direction": [0.0, 1.0, 0.0]}, "direction"),
        ({"direction": [-1.0, 0.0, 0.0]}, "direction"),
        ({"direction": [0.0, 0.0, 0.0]}, "direction"),
        ({"ellipse": "ear"}, "ellipse"),
    ):
        body = {"origin": [-0.01, 0.0, 0.0], "direction": [1.0, 0.0, 0.0], "ellipse": "nostril", **bad}
        r = api_sqlite.post(url, json=body)
        assert r.status_code == 422 and r.json()["message"].startswith(field), r.json()
    r = api_sqlite.post(url, json={"origin": [0, 0, 0], "direction": [1, 0, 0], "ellipse": "target"})
    assert r.status_code == 200


def test_clearance(api_sqlite):
    target = get_anatomy("bent_tube").target_ellipse.center
    r = api_sqlite.post(
        "/api/v1/anatomies/bent_tube/clearance", json={"start": [0, 0, 0], "end": list(target)}
    )
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["clearance_m"] == pytest.approx(clearance("bent_tube", [0, 0, 0], target)["clearance_m"])
    r = api_sqlite.post(
        "/api/v1/anatomies/bent_tube/clearance", json={"start": [0, 0, 0], "end": [1e-7, 0, 0]}
    )
    assert r.status_code == 422 and r.json()["message"].startswith("end:")
    r = api_sqlite.post(
        "/api/v1/anatomies/bent_tube/clearance",
        json={"start": [0, 0, 0], "end": list(target), "radius": 0.5},
    )
    assert r.status_code == 422 and r.json()["message"].startswith("radius:")


def test_paths_resolve_both_forms(api_sqlite):
    target = list(get_anatomy("bent_tube").target_ellipse.center)
    r = api_sqlite.post(
        "/api/v1/paths/resolve", json={"anatomy": "bent_tube", "start": [0, 0, 0], "end": target}
    )
    assert r.status_code == 200, r.text
    two_points = r.json()
    r = api_sqlite.post(
        "/api/v1/paths/resolve",
        json={
            "anatomy": "bent_tube",
            "start": [0, 0, 0],
            "pitch_deg": two_points["pitch_deg"],
            "yaw_deg": two_points["yaw_deg"],
        },
    )
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(r.json()["end"], target, atol=1e-9)
    r = api_sqlite.post(
        "/api/v1/paths/resolve",
        json={"anatomy": "bent_tube", "start": [0, 0, 0], "pitch_deg": 40, "yaw_deg": 0},
    )
    assert r.status_code == 422 and r.json()["message"].startswith("pitch_deg:")
    r = api_sqlite.post(
        "/api/v1/paths/resolve",
        params={"check": "false"},
        json={"anatomy": "bent_tube", "start": [0, 0, 0], "pitch_deg": 40, "yaw_deg": 0},
    )
    assert r.status_code == 200
    r = api_sqlite.post(
        "/api/v1/paths/resolve", json={"anatomy": "nowhere", "start": [0, 0, 0], "end": target}
    )
    assert r.status_code == 422 and r.json()["message"].startswith("anatomy:")
