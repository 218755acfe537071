"""/health, /ready, /metrics, the OpenAPI schema and the migrations."""

from __future__ import annotations

import time

from prometheus_client.parser import text_string_to_metric_families
from swabsim.service import db

from .conftest import make_config
from .utils.factories import simulate_body, wait_job


def test_health_ready_metrics(api):
    assert api.get("/health").json() == {"status": "ok"}
    ready = api.get("/ready")
    assert ready.status_code == 200 and ready.json()["workers"] == 1 and ready.json()["database"] == "ok"
    jid = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.1)).json()["id"]
    wait_job(lambda j: api.get(f"/api/v1/jobs/{j}").json(), jid, timeout=60)
    r = api.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    fams = {f.name: f for f in text_string_to_metric_families(r.text)}
    jobs = {(s.labels["kind"], s.labels["state"]): s.value for s in fams["swabsim_jobs"].samples}
    assert jobs[("simulate", "succeeded")] == 1
    counts = [s for s in fams["swabsim_job_duration_seconds"].samples if s.name.endswith("_count")]
    assert counts and counts[0].value == 1
    assert [s.value for s in fams["swabsim_workers"].samples] == [1]
    assert fams["swabsim_simulation_steps_per_second"].samples[0].value > 0


def test_not_ready_without_workers(tmp_path):
    from fastapi.testclient import TestClient
    from swabsim.service.main import create_app

    app = create_app(make_config(tmp_path), scheduler="tcp://127.0.0.1:9")  # nothing listens there
    with TestClient(app) as c:
        r = c.get("/ready")
        assert r.status_code == 503 and r.json()["workers"] == 0 and r.json()["database"] == "ok"
        # jobs are still accepted and stay queued until a scheduler is reachable
        r = c.post("/api/v1/jobs/simulate", json=simulate_body())
        assert r.status_code == 202 and c.get(f"/api/v1/jobs/{r.json()['id']}").json()["state"] == "queued"
        # long poll: nothing changes, so the answer comes after wait_s with the same revision
        rev = r.json()["revision"]
        t0 = time.monotonic()
        same = c.get(f"/api/v1/jobs/{r.json()['id']}", params={"revision": rev, "wait_s": 0.5}).json()
        assert 0.5 <= time.monotonic() - t0 < 3.0 and same["revision"] == rev
        # ... and at once when the revision asked about is not the current one
        t0 = time.monotonic()
        c.get(f"/api/v1/jobs/{r.json()['id']}", params={"revision": rev + 7, "wait_s": 5})
        assert time.monotonic() - t0 < 1.0
        # a cancel is a change: a long poll in progress returns with the new state
        import threading

        got = {}
        th = threading.Thread(
            target=lambda: got.update(
                c.get(f"/api/v1/jobs/{r.json()['id']}", params={"revision": rev, "wait_s": 10}).json()
            )
        )
        th.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        c.post(f"/api/v1/jobs/{r.json()['id']}/cancel")
        th.join(10)
        assert got["state"] == "cancelled" and time.monotonic() - t0 < 2.0


def test_openapi(api_sqlite):
    spec = api_sqlite.get("/openapi.json").json()
    for kind in ("simulate", "optimize", "sweep", "perturb", "spans"):
        assert f"/api/v1/jobs/{kind}" in spec["paths"]
    body = spec["paths"]["/api/v1/jobs/simulate"]["post"]["requestBody"]["content"]["application/json"][
        "schema"
    ]
    assert body["$ref"].endswith("SimulateParams")
    assert "/api/v1/jobs/{job_id}/events" in spec["paths"] and "/metrics" in spec["paths"]
    assert api_sqlite.get("/docs").status_code == 200


def test_openapi_documents_the_servers_400_on_every_operation(api_sqlite):
    """uvicorn answers 400 "Invalid HTTP request received." to a request it cannot parse (a request
    line over h11's 16 kB, found by the live fuzz run with a 16 kB query string), before any route:
    every operation documents it, so a client (and schemathesis) expects it."""
    spec = api_sqlite.get("/openapi.json").json()
    ops = [
        op
        for item in spec["paths"].values()
        for m, op in item.items()
        if m in ("get", "post", "put", "delete")
    ]
    assert len(ops) >= 20
    assert all("400" in op["responses"] for op in ops)
    assert "16 kB" in spec["paths"]["/api/v1/anatomies"]["post"]["responses"]["400"]["description"]


def test_migrations_match_the_models(tmp_path, pg_url):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext
    from swabsim.service.core.config import normalise_database_url
    from swabsim.service.models import metadata

    for url in (f"sqlite:///{tmp_path / 'm.db'}", pg_url):
        url = normalise_database_url(url)
        db.migrate(url)
        db.migrate(url)  # idempotent
        with db.get_engine(url).connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), metadata)
            assert diff == [], diff
