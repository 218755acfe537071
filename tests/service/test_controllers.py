"""The controllers over REST: GET /api/v1/kinds publishes their parameters, bad values get 422
naming the field, and a velocity and an admittance run give the same summary from Python, the CLI
and a job on the worker pool."""

from __future__ import annotations

import json

import pytest
from swabsim.cli import main
from swabsim.studies import kinds
from swabsim.studies.runner import run_job

from .test_kinds import _argv, _strip, assert_close
from .utils.factories import simulate_body, wait_job


def test_kinds_publish_the_controller(api_sqlite):
    doc = api_sqlite.get("/api/v1/kinds").json()
    for k in doc["kinds"]:
        if not k["simulates"]:
            continue
        lim, d = k["limits"], k["defaults"]
        assert lim["controller"]["choices"] == ["constant-force", "velocity", "admittance"], k["name"]
        dwell = 0.3 if k["name"] == "compare-controllers" else 0.0  # (it needs the detector to see the wall)
        assert d["controller"] == "constant-force" and d["abort_force"] is None and d["dwell"] == dwell
        assert lim["speed"] == {"gt": 0.0, "le": 1.0, "unit": "m/s"}
        assert lim["abort_force"]["unit"] == "N" and lim["detect_window"]["unit"] == "s"
        assert d["admittance"] == [0.5, 10.0, 20.0]
    p = doc["parameters"]
    assert p["force_limit"]["flag"] == "--force-limit" and p["admittance"]["unit"] == "kg, N s/m, N/m"
    assert p["controller"]["physics"] == "Controller.kind"


@pytest.mark.parametrize(
    "change, field",
    [
        ({"controller": "pid"}, "controller"),
        ({"speed": 0.0}, "speed"),
        ({"speed": -0.1}, "speed"),
        ({"force_limit": 0.0}, "force_limit"),
        ({"abort_force": -1.0}, "abort_force"),
        ({"admittance": [0.5, 0.0, 20.0]}, "admittance.1"),
        ({"admittance": [0.5, 10.0]}, "admittance"),
        ({"detect_rise": float("nan")}, "detect_rise"),
        ({"dwell": 6.0}, "dwell"),
    ],
)
def test_bad_controller_bodies(api_sqlite, change, field):
    body = simulate_body(**change)
    r = api_sqlite.post(
        "/api/v1/jobs/simulate",
        content=json.dumps(body, allow_nan=True),
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422, r.text
    head = r.json()["message"].split(":")[0]
    assert head == field or head.startswith(field + "."), r.json()["message"]


@pytest.mark.parametrize(
    "extra",
    [
        {"controller": "velocity", "speed": 0.1, "force": 0.2, "abort_force": 0.5},
        {"controller": "admittance", "admittance": [0.4, 8.0, 15.0], "force": 0.2, "dwell": 0.05},
    ],
    ids=["velocity", "admittance"],
)
def test_cli_rest_python_same_result(api_sqlite, capsys, extra):
    body = simulate_body(nodes=11, time_limit=0.5, **extra)
    py = _strip(run_job("simulate", body).summary)
    rc = main(_argv("simulate", body))
    out, err = capsys.readouterr()
    assert rc == 0, err
    r = api_sqlite.post("/api/v1/jobs/simulate", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=120)
    assert job["state"] == "succeeded", job
    raw = api_sqlite.get(f"/api/v1/jobs/{job['id']}/result").json()
    assert_close(_strip(json.loads(out)), py)
    assert_close(_strip(raw), py)
    assert py["controller"]["kind"] == extra["controller"]
    kinds.get("simulate").summary.model_validate(raw)
