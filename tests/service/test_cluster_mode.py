"""Cluster mode: the API against an external ``dask scheduler`` with two ``dask worker`` processes
started separately on loopback; a sweep fans its chunks out over both workers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from .conftest import app_client, make_config
from .utils.factories import free_port, wait_job


@pytest.fixture
def external_cluster(service_env, tmp_path):
    bin_dir = os.path.dirname(sys.executable)
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    logs = []

    def start(args):
        log = open(tmp_path / f"dask-{len(procs)}.log", "wb")
        logs.append(log.name)
        procs.append(
            subprocess.Popen(
                [os.path.join(bin_dir, "dask"), *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )

    start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
    time.sleep(1.0)
    for _ in range(2):
        start(["worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1"])
    try:
        yield addr
    finally:
        for p in reversed(procs):  # test processes: no need for a graceful exit
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(20)


@pytest.mark.slow
def test_sweep_fans_out_over_two_external_workers(external_cluster, tmp_path):
    from distributed import get_task_stream

    cfg = make_config(tmp_path, dask_scheduler=external_cluster)
    with app_client(cfg, None) as api:
        ex = api.app.state.swabsim.executor
        t_end = time.monotonic() + 60
        while ex.n_workers() < 2:
            assert time.monotonic() < t_end, "the two dask workers did not join"
            time.sleep(0.2)
        assert api.get("/ready").json()["workers"] == 2
        with get_task_stream(client=ex.client) as ts:
            r = api.post(
                "/api/v1/jobs/sweep",
                json={"anatomy": "bent_tube", "samples": 300, "time_limit": 0.1, "bins": 2, "seed": 3},
            )
            assert r.status_code == 202, r.text
            job = wait_job(lambda j: api.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=180)
        assert job["state"] == "succeeded", job
        summary = api.get(f"/api/v1/jobs/{job['id']}/result").json()
        assert summary
        workers = {rec["worker"] for rec in ts.data if not rec["key"].startswith("swabsim-job-")}
        assert len(workers) == 2, ts.data
