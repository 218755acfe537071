"""``--tissue mucosa`` end to end: the same insertion through the CLI, REST and Python runs the mucosa
law with the requested modulus and thickness, records them, and differs from the paper law."""

from __future__ import annotations

import json

from swabsim.cli import main
from swabsim.studies.runner import run_job

from .test_kinds import _argv, _strip, assert_close
from .utils.factories import target_center, wait_job


def test_tissue_mucosa_cli_rest_python(api_sqlite, capsys):
    body = {
        "anatomy": "bent_tube",
        "start": [0.0, 0.0, 0.0],
        "end": target_center("bent_tube"),
        "force": 0.3,
        "nodes": 11,
        "time_limit": 0.5,
        "tissue": "mucosa",
        "mucosa_modulus": 2.5e5,
        "mucosa_thickness": 1.0e-3,
        "relaxation_time": 0.5,
    }
    py = _strip(run_job("simulate", body).summary)
    rc = main(_argv("simulate", body))
    out, err = capsys.readouterr()
    assert rc == 0, err
    r = api_sqlite.post("/api/v1/jobs/simulate", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=180)
    assert job["state"] == "succeeded", job
    rest = _strip(api_sqlite.get(f"/api/v1/jobs/{job['id']}/result").json())
    assert_close(_strip(json.loads(out)), py)
    assert_close(rest, py)
    t = py["tissue"]
    assert (t["law"], t["mucosa_modulus"], t["mucosa_thickness"], t["relaxation_time"]) == (
        "mucosa",
        2.5e5,
        1.0e-3,
        0.5,
    )
    assert py["escaped"] is False and py["max_compression_mm"] >= 0.0
    paper = _strip(run_job("simulate", {**body, "tissue": "paper"}).summary)
    assert paper["tissue"]["law"] == "paper"
    assert (paper["max_contact_force_N"], paper["steps"]) != (py["max_contact_force_N"], py["steps"])
