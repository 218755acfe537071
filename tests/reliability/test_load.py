"""Load (``scripts/load_test.py``): 50 concurrent clients submit small simulations and poll
``GET /jobs/{id}`` on loopback against ``swabsim serve`` with a token, a separate ``dask scheduler``
and two ``dask worker`` processes (the docker-compose topology). No errors, no 5xx, every job
submitted is stored once and succeeds, and the token is in no log. The suite's run is 8 s; the
documented 60 s runs (p50/p95 of GET /jobs/{id} while the pool is busy) are in docs/reliability.md."""

from __future__ import annotations

import json
import os
import uuid

import load_test
import pytest

PG_ADMIN_URL = os.environ.get("SWABSIM_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/test")

#: far above the goal (p95 < 100 ms, see docs/reliability.md): fails when the API stalls (an event
#: loop blocked by synchronous work answers in seconds), not when a shared CI machine is slow
#: a bound that catches a hung or serialised API, not a speed goal (machines differ; the latency
#: itself is the bench row get_job_p95_ms): 1030 ms was measured here at load 2-8 with CI's suite running
P95_BOUND_MS = 5000.0


def _check(rep: dict, p95_bound_ms: float) -> None:
    text = json.dumps(rep, indent=1)
    assert rep["errors"] == 0 and rep["server_errors"] == 0, text
    assert rep["jobs_submitted"] >= rep["clients"], text  # every client got at least one job through
    assert rep["jobs_distinct"] == rep["jobs_submitted"], text
    assert rep["jobs_in_store"] == rep["jobs_submitted"] + rep["store_jobs_before_load"], text
    assert rep["terminal_states"] == {"succeeded": rep["jobs_submitted"]}, text
    assert not rep["token_in_server_log"], "the API token appears in a server or worker log"
    assert rep["server_exit_code"] == 0, text  # stopped cleanly on SIGTERM
    assert rep["get_job_busy"]["n"] >= 100, text  # the pool really was busy while clients polled
    assert rep["get_job_busy"]["p95_ms"] < p95_bound_ms, text
    # /metrics agrees: both workers seen, every job counted as succeeded with its duration
    m = rep["metrics"]
    assert m["workers"] == rep["workers"], text
    assert m["jobs"].get("simulate/succeeded") == rep["jobs_in_store"], text
    assert m["durations_counted"] == m["jobs"]["simulate/succeeded"] and m["steps_per_second"] > 0, text
    assert load_test.ok(rep)


@pytest.fixture
def pg_database():
    import psycopg

    name = f"swabsim_load_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    yield PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.timeout(600)
def test_50_clients_submit_and_poll(workdir, pg_database):
    """The docker-compose topology: API, scheduler and two workers as separate processes, PostgreSQL."""
    rep = load_test.run(
        workdir,
        clients=50,
        duration=8.0,
        poll_s=0.2,
        n_workers=2,
        external=True,
        database_url=pg_database,
        log=lambda m: None,
    )
    assert rep["database"] == "postgresql"
    _check(rep, P95_BOUND_MS)


@pytest.mark.benchmark
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("external", [True, False], ids=["external-scheduler", "localcluster"])
def test_full_load_60s(workdir, external):
    """The documented run: 50 clients for 60 s; the goal p95 < 100 ms is asserted here."""
    rep = load_test.run(workdir, clients=50, duration=60.0, poll_s=0.2, n_workers=2, external=external)
    print(json.dumps(rep, indent=1))
    _check(rep, 100.0)
