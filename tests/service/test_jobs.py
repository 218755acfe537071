"""Job lifecycle through the API, on SQLite and on PostgreSQL: create, get, list (filters and
pages), events, results (JSON, NPZ, trace), and the other job kinds once the studies provide them."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from .utils.factories import simulate_body, wait_job


def _get(api):
    return lambda jid: api.get(f"/api/v1/jobs/{jid}").json()


def test_simulate_lifecycle(api):
    body = simulate_body(time_limit=0.5)
    r = api.post("/api/v1/jobs/simulate", json=body)
    assert r.status_code == 202, r.text
    created = r.json()
    assert created["state"] == "queued" and created["kind"] == "simulate"
    assert r.headers["location"] == f"/api/v1/jobs/{created['id']}"
    job = wait_job(_get(api), created["id"], timeout=90)
    assert job["state"] == "succeeded", job
    assert job["progress"] == 1.0 and job["attempts"] == 1 and job["error"] is None
    assert job["started_at"] and job["finished_at"] and job["run_s"] > 0 and job["queued_s"] >= 0
    assert next(m["text"] for m in job["messages"]) == "queued" and job["messages"][-1]["text"] == "succeeded"
    assert job["result"]["trace"] is True and "trace.json" in job["result"]["files"]

    # the same job run directly gives the same summary (the keys of `swabsim simulate --json`)
    from swabsim.studies.runner import run_job

    direct = run_job("simulate", body)
    summary = api.get(f"/api/v1/jobs/{job['id']}/result").json()
    assert set(summary) == set(direct.summary)
    assert summary["steps"] == direct.summary["steps"]
    assert summary["reached"] == direct.summary["reached"]
    assert summary["objective"] == pytest.approx(direct.summary["objective"])
    assert summary["final_tip"] == pytest.approx(list(direct.summary["final_tip"]), abs=1e-12)

    r = api.get(f"/api/v1/jobs/{job['id']}/result/arrays")
    assert r.status_code == 200
    with np.load(io.BytesIO(r.content)) as z:
        assert sorted(z.files) == sorted(job["result"]["arrays"]) == sorted(direct.arrays)
        np.testing.assert_allclose(z["trace_nodes"], direct.arrays["trace_nodes"], atol=1e-12)

    trace = api.get(f"/api/v1/jobs/{job['id']}/result/trace").json()
    assert trace == json.loads(direct.files["trace.json"])
    assert api.get(f"/api/v1/jobs/{job['id']}/result/files/trace.json").content == direct.files["trace.json"]
    assert api.get(f"/api/v1/jobs/{job['id']}/result/figures/nope").status_code == 404


def test_list_filter_and_paginate(api):
    ids = [
        api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.05)).json()["id"] for _ in range(3)
    ]
    for jid in ids:
        wait_job(_get(api), jid, timeout=90)
    bad = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.05))
    assert bad.status_code == 202
    api.post(f"/api/v1/jobs/{bad.json()['id']}/cancel")
    wait_job(_get(api), bad.json()["id"])

    page = api.get("/api/v1/jobs", params={"limit": 2}).json()
    assert page["total"] == 4 and len(page["items"]) == 2 and page["limit"] == 2 and page["offset"] == 0
    rest = api.get("/api/v1/jobs", params={"limit": 2, "offset": 2}).json()
    seen = [j["id"] for j in page["items"] + rest["items"]]
    assert sorted(seen) == sorted(ids + [bad.json()["id"]]) and len(set(seen)) == 4
    created = [j["created_at"] for j in page["items"] + rest["items"]]
    assert created == sorted(created, reverse=True)  # newest first

    done = api.get("/api/v1/jobs", params={"state": "succeeded", "kind": "simulate"}).json()
    states = {j["id"]: j["state"] for j in done["items"]}
    assert all(s == "succeeded" for s in states.values())
    assert done["total"] == sum(1 for j in page["items"] + rest["items"] if j["state"] == "succeeded")
    assert api.get("/api/v1/jobs", params={"kind": "sweep"}).json()["total"] == 0
    assert api.get("/api/v1/jobs", params={"state": "bogus"}).status_code == 422


def test_unknown_job_and_result_before_success(api):
    assert api.get("/api/v1/jobs/0123456789abcdef0123456789abcdef").status_code == 404
    assert api.get("/api/v1/jobs/0123456789abcdef0123456789abcdef/result").status_code == 404
    assert api.post("/api/v1/jobs/0123456789abcdef0123456789abcdef/cancel").status_code == 404
    assert api.get("/api/v1/jobs/0123456789abcdef0123456789abcdef/events").status_code == 404
    jid = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=3.0)).json()["id"]
    r = api.get(f"/api/v1/jobs/{jid}/result")
    assert r.status_code == 409 and "succeeded" in r.json()["detail"]
    api.post(f"/api/v1/jobs/{jid}/cancel")
    wait_job(_get(api), jid)


def test_event_stream(api):
    jid = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.3)).json()["id"]
    events = []
    with api.stream("GET", f"/api/v1/jobs/{jid}/events") as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        event = {}
        for line in r.iter_lines():
            if not line:
                if event:
                    events.append(event)
                event = {}
                continue
            key, _, value = line.partition(":")
            event[key] = value.strip()
            if event.get("event") == "end" and "data" in event:
                events.append(event)
                break
    kinds = [e.get("event") for e in events]
    assert kinds[0] == "job" and kinds[-1] == "end"
    assert json.loads(events[-1]["data"])["state"] == "succeeded"
    revisions = [int(e["id"]) for e in events if e.get("event") == "job"]
    assert revisions == sorted(revisions) and len(set(revisions)) == len(revisions)
    last = json.loads([e for e in events if e.get("event") == "job"][-1]["data"])
    assert last["state"] == "succeeded" and "params" not in last


# small, valid parameters for each of the other kinds
OTHER_KINDS = {
    "optimize": {
        "anatomy": "bent_tube",
        "force": 0.05,
        "time_limit": 0.3,
        "max_evaluations": 10,
        "starts": 1,
    },
    "sweep": {"anatomy": "bent_tube", "samples": 4, "time_limit": 0.2, "bins": 2, "seed": 1},
    "perturb": {
        "anatomy": "bent_tube",
        "force": 0.05,
        "time_limit": 0.2,
        "grid": 2,
        "modes": ["translate"],
        "center": {"start": [0.0, 0.0, 0.0], "end": None},
    },
    "spans": {"anatomy": "bent_tube", "samples": 4, "time_limit": 0.2, "thresholds": [0.05], "seed": 1},
}


@pytest.mark.parametrize("kind", sorted(OTHER_KINDS))
def test_other_kinds_lifecycle(api, kind):
    body = dict(OTHER_KINDS[kind])
    if kind == "perturb":
        from .utils.factories import target_center

        body["center"] = {"start": [0.0, 0.0, 0.0], "end": target_center("bent_tube")}
    r = api.post(f"/api/v1/jobs/{kind}", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(_get(api), r.json()["id"], timeout=150)
    assert job["state"] == "succeeded", job
    summary = api.get(f"/api/v1/jobs/{job['id']}/result").json()
    assert isinstance(summary, dict) and summary
    for name in job["result"]["figures"]:
        png = api.get(f"/api/v1/jobs/{job['id']}/result/figures/{name}")
        assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    if job["result"]["arrays"]:
        assert api.get(f"/api/v1/jobs/{job['id']}/result/arrays").status_code == 200
