"""Bad requests get 422 with a message that names the field and the limit."""

from __future__ import annotations

import json

import pytest
from swabsim.studies.params import LIMITS

from .utils.factories import simulate_body


def _post(api, kind, body):
    return api.post(
        f"/api/v1/jobs/{kind}",
        content=json.dumps(body, allow_nan=True),
        headers={"Content-Type": "application/json"},
    )


CASES = [
    ("simulate", {"force": float("nan")}, "force", None),
    ("simulate", {"force": float("inf")}, "force", None),
    ("simulate", {"force": "strong"}, "force", None),
    ("simulate", {"force": 5.0}, "force", f"le={LIMITS.max_force_N}"),
    ("simulate", {"time_limit": 61.0}, "time_limit", f"le={LIMITS.max_time_limit_s}"),
    ("simulate", {"nodes": 201}, "nodes", f"le={LIMITS.max_nodes}"),
    ("simulate", {"start": [0.0, float("nan"), 0.0]}, "start.1", None),
    ("simulate", {"start": [0.0, 0.0]}, "start", None),
    ("simulate", {"colour": "red"}, "colour", None),
    ("simulate", {"anatomy": "atlantis"}, "anatomy", None),
    ("simulate", {"anatomy": "../etc/passwd"}, "anatomy", None),
    ("simulate", {"start": [0.0, 0.01, 0.0]}, "start", None),  # outside the nostril ellipse
    ("simulate", {"end": [0.02, 0.0, 0.0]}, "end", None),  # not on the target ellipse
    ("simulate", {"pitch_deg": 5.0}, "path", None),  # end and angles together
    ("sweep", {"samples": LIMITS.max_samples + 1}, "samples", f"le={LIMITS.max_samples}"),
    ("perturb", {"grid": LIMITS.max_grid + 1}, "grid", f"le={LIMITS.max_grid}"),
    ("sweep", {"force_min": 0.1, "force_max": 0.05}, "force_max", None),
    # no point of the phantom's nostril ellipse leaves a 4.4 mm tip clear of tissue
    ("sweep", {"anatomy": "phantom", "clear_starts": True, "swab_radius": 0.0044}, "clear_starts", "ge=0.02"),
]


@pytest.mark.parametrize("kind,change,field,limit", CASES)
def test_bad_job_bodies(api_sqlite, kind, change, field, limit):
    body = simulate_body() if kind == "simulate" else {"anatomy": "bent_tube"}
    body.update(change)
    r = _post(api_sqlite, kind, body)
    assert r.status_code == 422, r.text
    out = r.json()
    head = out["message"].split(":")[0]
    assert head == field or head.startswith(field + "."), out["message"]
    if limit:
        assert limit in out["message"]
    assert out["detail"] and all("loc" in e and "msg" in e for e in out["detail"])
    if field == "anatomy" and change["anatomy"] == "atlantis":
        assert "bent_tube" in out["message"]  # names the known ones
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0  # nothing was queued


def test_bad_queries_and_kinds(api_sqlite):
    r = api_sqlite.post("/api/v1/jobs/teleport", json={})
    assert r.status_code == 422 and r.json()["message"].startswith("kind:")
    assert api_sqlite.get("/api/v1/jobs", params={"limit": 0}).status_code == 422
    r = api_sqlite.get("/api/v1/jobs", params={"limit": 10_000})
    assert r.status_code == 422 and "limit" in r.json()["message"] and "le=500" in r.json()["message"]
    assert api_sqlite.get("/api/v1/jobs", params={"offset": -1}).status_code == 422
    r = api_sqlite.post(
        "/api/v1/jobs/simulate", content=b"{not json", headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422


def test_body_size_limit(api_sqlite):
    big = simulate_body()
    big["pad"] = "x" * (2 * 1024 * 1024)
    r = api_sqlite.post("/api/v1/jobs/simulate", json=big)
    assert r.status_code == 413
