"""Durability: an API killed mid-job and restarted finishes the job; a worker killed mid-job is
retried, or the job fails with the reason; cancel stops the work; result writing is idempotent and
checked on read; SQLite takes concurrent writers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import pytest
from swabsim.service import crud, db
from swabsim.service.worker import execute_job

from .conftest import app_client, local_cluster, make_config
from .utils.factories import free_port, long_simulate_body, simulate_body, wait_job


def _get(api):
    return lambda jid: api.get(f"/api/v1/jobs/{jid}").json()


def _running(job):
    return job["state"] == "running" and job["progress"] > 0.0


# --- API killed and restarted -------------------------------------------------------------------


def _start_server(data_dir, port):
    env = {**os.environ, "SWABSIM_DATA_DIR": str(data_dir), "SWABSIM_LOG_LEVEL": "INFO"}
    env.pop("SWABSIM_DATABASE_URL", None)
    log = open(data_dir / f"serve-{time.time_ns()}.log", "wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swabsim",
            "serve",
            "--no-viewer",
            "--workers",
            "1",
            "--port",
            str(port),
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    t_end = time.monotonic() + 90
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise AssertionError(f"serve exited with {proc.returncode}: {open(log.name).read()[-3000:]}")
        try:
            if httpx.get(url + "/ready", timeout=2).status_code == 200:
                return proc, url, log.name
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("serve did not become ready")


def _group_alive(pgid) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.slow
def test_api_killed_mid_job_then_restarted_completes(tmp_path, service_env):
    data = tmp_path / "data"
    data.mkdir()
    port = free_port()
    proc, url, _ = _start_server(data, port)
    try:
        jid = httpx.post(url + "/api/v1/jobs/simulate", json=long_simulate_body(2.0), timeout=10).json()["id"]
        get = lambda j: httpx.get(f"{url}/api/v1/jobs/{j}", timeout=10).json()
        wait_job(get, jid, states=("running",), cond=_running, timeout=60)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the API, its scheduler and its workers: a crash
        proc.wait(10)
    t_end = time.monotonic() + 10
    while _group_alive(proc.pid) and time.monotonic() < t_end:
        time.sleep(0.1)

    proc2, url, log2 = _start_server(data, free_port())
    try:
        get = lambda j: httpx.get(f"{url}/api/v1/jobs/{j}", timeout=10).json()
        job = wait_job(get, jid, timeout=120)
        assert job["state"] == "succeeded", job
        assert job["attempts"] == 2  # claimed by the first worker, resubmitted after the restart
        summary = httpx.get(f"{url}/api/v1/jobs/{jid}/result", timeout=10).json()
        assert summary["steps"] > 0
        # the restarted server logs JSON lines carrying the job id
        lines = [ln for ln in open(log2).read().splitlines() if jid in ln]
        assert any(f'"job_id":"{jid}"' in ln for ln in lines), lines[:5]
    finally:
        proc2.send_signal(signal.SIGTERM)  # graceful: API, cluster and workers all stop
        try:
            assert proc2.wait(60) == 0
            t_end = time.monotonic() + 20
            while _group_alive(proc2.pid) and time.monotonic() < t_end:
                time.sleep(0.2)
            assert not _group_alive(proc2.pid), "worker processes outlived `swabsim serve`"
        finally:
            if _group_alive(proc2.pid):
                os.killpg(proc2.pid, signal.SIGKILL)


# --- a worker killed ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kill_cluster(service_env):
    c = local_cluster()
    yield c
    c.close()


def _kill_worker(app_state):
    pids = app_state.executor.client.run(os.getpid)
    assert len(pids) == 1
    os.kill(next(iter(pids.values())), signal.SIGKILL)


@pytest.mark.slow
def test_worker_killed_mid_job_is_retried(kill_cluster, tmp_path):
    with app_client(make_config(tmp_path), kill_cluster.scheduler_address) as api:
        jid = api.post("/api/v1/jobs/simulate", json=long_simulate_body(2.0)).json()["id"]
        wait_job(_get(api), jid, states=("running",), cond=_running, timeout=60)
        _kill_worker(api.app.state.swabsim)
        job = wait_job(_get(api), jid, timeout=120)
        assert job["state"] == "succeeded", job
        assert job["attempts"] == 2


@pytest.mark.slow
def test_worker_killed_beyond_retries_fails_with_reason(kill_cluster, tmp_path):
    sched = kill_cluster.scheduler
    old = sched.allowed_failures
    sched.allowed_failures = 0
    try:
        with app_client(make_config(tmp_path), kill_cluster.scheduler_address) as api:
            state = api.app.state.swabsim
            assert state.executor.wait_connected(60)
            jid = api.post("/api/v1/jobs/simulate", json=long_simulate_body(10.0)).json()["id"]
            wait_job(_get(api), jid, states=("running",), cond=_running, timeout=60)
            _kill_worker(state)
            job = wait_job(_get(api), jid, timeout=60)
            assert job["state"] == "failed"
            assert "worker process died" in job["error"] and "KilledWorker" in job["error"]
            assert api.get(f"/api/v1/jobs/{jid}/result").status_code == 409
    finally:
        sched.allowed_failures = old


# --- cancel -----------------------------------------------------------------------------------


def test_cancel_running_job_stops_the_work(api_sqlite):
    api = api_sqlite
    jid = api.post("/api/v1/jobs/simulate", json=long_simulate_body(60.0)).json()["id"]
    wait_job(_get(api), jid, states=("running",), cond=_running, timeout=60)
    queued = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.05)).json()["id"]
    cancelled_queued = api.post(f"/api/v1/jobs/{queued}/cancel")
    assert cancelled_queued.status_code == 202 and cancelled_queued.json()["state"] == "cancelled"

    t0 = time.monotonic()
    r = api.post(f"/api/v1/jobs/{jid}/cancel")
    assert r.status_code == 202 and r.json()["cancel_requested"] is True
    job = wait_job(_get(api), jid, timeout=10)
    assert job["state"] == "cancelled" and time.monotonic() - t0 < 5.0
    # the only worker thread is free again: a short job runs at once (the cancelled one had ~60 s left)
    short = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.05)).json()["id"]
    assert wait_job(_get(api), short, timeout=20)["state"] == "succeeded"
    assert _get(api)(queued)["attempts"] == 0  # never ran
    assert _get(api)(jid)["attempts"] == 1
    # cancelling a finished job changes nothing
    assert api.post(f"/api/v1/jobs/{short}/cancel").json()["state"] == "succeeded"


# --- idempotent results, integrity ----------------------------------------------------------------


def test_result_writing_is_idempotent_and_runs_cannot_overwrite(tmp_path, service_env):
    cfg = make_config(tmp_path)
    db.migrate(cfg.database_url)
    engine = db.get_engine(cfg.database_url)
    from swabsim.studies.params import SimulateParams

    params = SimulateParams(**simulate_body(time_limit=0.05)).model_dump(mode="json")
    row = crud.create_job(engine, "simulate", params)
    assert execute_job(row["id"], cfg.database_url, str(cfg.results_dir)) == "succeeded"
    first = crud.get_job(engine, row["id"])
    # running it again (a duplicate delivery) changes nothing
    assert execute_job(row["id"], cfg.database_url, str(cfg.results_dir)) == "skipped"
    again = crud.get_job(engine, row["id"])
    assert again["artifacts"] == first["artifacts"] and again["revision"] == first["revision"]
    run_dirs = list((cfg.results_dir / row["id"]).iterdir())
    assert [d.name for d in run_dirs] == [first["artifacts"]["run"]]
    assert not list(cfg.results_dir.rglob("*.tmp"))

    # two runs of one job: only the latest claim may write the outcome
    row2 = crud.create_job(engine, "simulate", params)
    assert crud.claim_job(engine, row2["id"], "a" * 32, "w1")["run_id"] == "a" * 32
    assert crud.claim_job(engine, row2["id"], "b" * 32, "w2")["attempts"] == 2
    assert not crud.heartbeat(engine, row2["id"], "a" * 32, progress=0.5)
    assert not crud.finish_job(engine, row2["id"], "a" * 32, "succeeded", summary={"x": 1})
    assert crud.finish_job(engine, row2["id"], "b" * 32, "succeeded", summary={"x": 2})
    assert not crud.finish_job(engine, row2["id"], "b" * 32, "failed", error="late")
    final = crud.get_job(engine, row2["id"])
    assert final["state"] == "succeeded" and final["summary"] == {"x": 2} and final["error"] is None


def test_corrupted_or_missing_result_is_refused(api_sqlite):
    api = api_sqlite
    jid = api.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.05)).json()["id"]
    assert wait_job(_get(api), jid, timeout=60)["state"] == "succeeded"
    state = api.app.state.swabsim
    row = crud.get_job(state.engine, jid)
    run_dir = state.config.results_dir / jid / row["artifacts"]["run"]
    trace = run_dir / "files" / "trace.json"
    data = bytearray(trace.read_bytes())
    data[10] ^= 0x01
    trace.write_bytes(bytes(data))
    r = api.get(f"/api/v1/jobs/{jid}/result/trace")
    assert r.status_code == 500 and "integrity" in r.json()["detail"]
    (run_dir / "arrays.npz").unlink()
    r = api.get(f"/api/v1/jobs/{jid}/result/arrays")
    assert r.status_code == 500 and "missing" in r.json()["detail"]
    assert api.get(f"/api/v1/jobs/{jid}/result").status_code == 200  # the JSON summary lives in the store


def test_atomic_write_leaves_no_half_file(tmp_path, monkeypatch):
    from swabsim.service import results
    from swabsim.studies.runner import JobOutput

    def boom(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(results.os, "replace", boom)
    with pytest.raises(OSError):
        results.write_results(
            tmp_path, "job", "run", JobOutput(summary={}, files={"trace.json": b"{}" * 1000})
        )
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


def test_sqlite_wal_and_concurrent_writers(tmp_path):
    cfg = make_config(tmp_path)
    db.migrate(cfg.database_url)
    engine = db.get_engine(cfg.database_url)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == db.SQLITE_BUSY_TIMEOUT_MS
    ids = []
    for i in range(4):
        row = crud.create_job(engine, "simulate", {"i": i})
        crud.claim_job(engine, row["id"], f"{i:032d}", "w")
        ids.append(row["id"])
    errors = []
    n_updates = 150

    def writer(i):
        eng = db.make_engine(cfg.database_url)  # its own pool, like another process
        try:
            for k in range(n_updates):
                assert crud.heartbeat(eng, ids[i], f"{i:032d}", progress=k / n_updates, message=f"step {k}")
        except Exception as exc:
            errors.append(exc)
        finally:
            eng.dispose()

    def reader():
        try:
            for _ in range(200):
                crud.list_jobs(engine, limit=10)
        except Exception as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)] + [
        threading.Thread(target=reader)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors[:3]
    for jid in ids:
        row = crud.get_job(engine, jid)
        assert row["revision"] == 2 + n_updates and row["message"] == f"step {n_updates - 1}"
