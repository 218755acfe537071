"""Service bugs found by the reliability tests, each with the test that found it in small."""

from __future__ import annotations

from .conftest import AUTH, binary_stl, box_triangles


def test_undecodable_json_body_is_a_422_with_a_message(offline_app):
    """Found by the fuzzer (test_api_fuzz): a JSON body that is not UTF-8 got FastAPI's undocumented
    400 "There was an error parsing the body"; it is now the documented 422 whose message names the
    body."""
    c = offline_app
    for path in ("/api/v1/jobs/simulate", "/api/v1/paths/resolve", "/api/v1/anatomies/bent_tube/pick"):
        r = c.post(
            path,
            content=b"\xff\xfe{",
            headers={"Content-Type": "application/json", **AUTH},
        )
        assert r.status_code == 422, (path, r.status_code, r.text)
        assert r.json()["message"].startswith("body: not valid JSON"), r.json()
        assert r.json()["detail"][0]["type"] == "json_invalid"
    # other HTTP errors keep their status and headers (FastAPI reads the body before it runs the
    # token check, so an unreadable body is refused with 422 even without a token)
    r = c.post("/api/v1/jobs/simulate", json={}, headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert c.get("/api/v1/jobs/0123").status_code == 404


def test_mesh_of_the_wrong_scale_is_refused_at_upload(offline_app):
    """Found by the bad-upload corpus (test_bad_uploads): a valid mesh of an absurd size (a 5 cm box
    declared in mm, a 5000-unit box, scale 1000) was queued (202) and only its import job failed; the
    import's units rule now runs at upload, so it is a 422 naming ``units`` and nothing is stored."""
    box = binary_stl(box_triangles())
    huge = binary_stl(box_triangles((5000, 5000, 5000)))
    c = offline_app
    for params, data, words in (
        ({"units": "mm"}, box, "absurd size"),
        ({"units": "m", "scale": 1000}, box, "absurd size"),
        ({}, huge, "no nasal airway"),
    ):
        r = c.post("/api/v1/anatomies", params={"name": "scaled", **params}, content=data, headers=AUTH)
        assert r.status_code == 422, (params, r.status_code, r.text)
        body = r.json()
        assert body["message"].startswith("units:") and words in body["message"], body
        assert body["detail"][0]["loc"] == ["query", "units"]
    assert c.get("/api/v1/jobs").json()["total"] == 0
    # the same box in its real units is accepted and queued
    r = c.post("/api/v1/anatomies", params={"name": "scaled"}, content=box, headers=AUTH)
    assert r.status_code == 202 and r.json()["kind"] == "import", r.text
