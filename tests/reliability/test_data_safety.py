"""Data safety, with real crashes: a worker process SIGKILLed at every point of writing a result
(half-written file, written but not renamed, renamed, before and after the commit) never leaves a
result that reads as success, and the job's next run recovers it; several processes write the
SQLite store at once (WAL, busy timeout) without an error.

Extends tests/service/test_durability.py, which checks WAL mode and the busy timeout, concurrent
writers as threads with their own engines, an atomic write whose rename fails, and idempotent
result writing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from reliability_harness import BENT_TUBE_END, normalise_arrays, normalise_summary

#: crashes inside ``swabsim.service.results.atomic_write`` (call k of arrays, trace, manifest) and
#: around the commit (``crud.finish_job``)
CRASH_POINTS = [
    f"write:{k}:{stage}" for k in (1, 2, 3) for stage in ("partial", "before_replace", "after_replace")
]
CRASH_POINTS += ["commit:before", "commit:after"]

_DRIVER = r"""
# A warm worker-like process: it imports the job code once, then forks one child per crash point;
# each child runs the job with a crash planted at its point and is SIGKILLed there.
import json, os, signal, sys, tempfile
from swabsim.service import crud, results
from swabsim.service.worker import execute_job
import swabsim.studies.runner  # noqa: F401  (warm imports, shared by the children)

db_url, results_dir = sys.argv[1:3]
plan = json.loads(sys.stdin.read())


def die():
    os.kill(os.getpid(), signal.SIGKILL)


def plant(point):
    where, _, rest = point.partition(":")
    if where == "write":
        k, stage = rest.split(":")
        k = int(k)
        original = results.atomic_write
        calls = [0]

        def atomic_write(path, data):
            calls[0] += 1
            if calls[0] != k:
                return original(path, data)
            path.parent.mkdir(parents=True, exist_ok=True)
            if stage == "partial":  # dies in the middle of writing the temporary file
                fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
                os.write(fd, data[: len(data) // 2])
                die()
            if stage == "before_replace":  # written and synced, not yet renamed
                fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
                os.write(fd, data)
                os.fsync(fd)
                die()
            out = original(path, data)  # after_replace: the file is in place, nothing after it ran
            die()
            return out

        results.atomic_write = atomic_write
    else:
        original_finish = crud.finish_job

        def finish_job(*a, **kw):
            if rest == "before":
                die()
            out = original_finish(*a, **kw)
            die()
            return out

        crud.finish_job = finish_job


out = {}
for job_id, point in plan:
    pid = os.fork()
    if pid == 0:
        try:
            plant(point)
            execute_job(job_id, db_url, results_dir)
        finally:
            os._exit(3)  # only reached if the planted crash did not happen
    _, status = os.waitpid(pid, 0)
    out[point] = os.WTERMSIG(status) if os.WIFSIGNALED(status) else -os.WEXITSTATUS(status)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A job store and results folder, the app on them (no workers: nothing is queued), and the
    undisturbed result of the simulation every crash test runs."""
    from fastapi.testclient import TestClient
    from swabsim.service import crud, db
    from swabsim.service.core.config import load_config
    from swabsim.service.main import create_app
    from swabsim.service.worker import execute_job
    from swabsim.settings import Settings
    from swabsim.studies.params import SimulateParams

    data = tmp_path_factory.mktemp("safety") / "data"
    # this process and the crashing ones share one cache folder (the propagators come from one place)
    mp = pytest.MonkeyPatch()
    mp.setenv("SWABSIM_DATA_DIR", str(data))
    mp.delenv("SWABSIM_CACHE_DIR", raising=False)
    cfg = load_config(
        Settings(data_dir=data), database_url=f"sqlite:///{data / 'swabsim.db'}", dask_scheduler=None
    )
    db.migrate(cfg.database_url)
    engine = db.get_engine(cfg.database_url)
    params = SimulateParams(
        anatomy="bent_tube", start=(0, 0, 0), end=BENT_TUBE_END, force=0.05, time_limit=0.2, nodes=11
    ).model_dump(mode="json")
    ref = crud.create_job(engine, "simulate", params)
    assert execute_job(ref["id"], cfg.database_url, str(cfg.results_dir)) == "succeeded"
    try:
        with TestClient(create_app(cfg, scheduler="tcp://127.0.0.1:9")) as client:
            yield {
                "cfg": cfg,
                "engine": engine,
                "params": params,
                "client": client,
                "reference": _result(client, ref["id"]),
            }
    finally:
        mp.undo()


def _result(client, jid):
    summary = client.get(f"/api/v1/jobs/{jid}/result")
    arrays = client.get(f"/api/v1/jobs/{jid}/result/arrays")
    trace = client.get(f"/api/v1/jobs/{jid}/result/trace")
    assert summary.status_code == arrays.status_code == trace.status_code == 200
    return normalise_summary(summary.json()), normalise_arrays(arrays.content), trace.content


def _crash_all(cfg, plan: list[tuple[str, str]]) -> dict[str, int]:
    """Run the crash driver on ``[(job id, point)]``; returns point -> the signal that ended it."""
    env = {
        **os.environ,
        "SWABSIM_DATA_DIR": str(cfg.data_dir),
        "SWABSIM_LOG_LEVEL": "WARNING",
        "OPENBLAS_NUM_THREADS": "1",  # no BLAS threads in a process that forks
        "OMP_NUM_THREADS": "1",
    }
    p = subprocess.run(
        [sys.executable, "-c", _DRIVER, cfg.database_url, str(cfg.results_dir)],
        input=json.dumps(plan).encode(),
        env=env,
        capture_output=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    return json.loads(p.stdout.decode().strip().splitlines()[-1])


def test_a_crash_at_any_point_of_writing_never_reads_as_success(store):
    import numpy as np
    from swabsim.service import crud
    from swabsim.service.results import read_artifact
    from swabsim.service.worker import execute_job

    cfg, engine, client = store["cfg"], store["engine"], store["client"]
    jobs = {point: crud.create_job(engine, "simulate", store["params"])["id"] for point in CRASH_POINTS}
    codes = _crash_all(cfg, [(jid, point) for point, jid in jobs.items()])
    ref_summary, ref_arrays, ref_trace = store["reference"]
    for point, jid in jobs.items():
        assert codes[point] == signal.SIGKILL, (point, codes[point])
        row = crud.get_job(engine, jid)
        if point == "commit:after":
            # committed before the crash: a complete, verified result
            assert row["state"] == "succeeded", (point, row["state"])
            man = row["artifacts"]
            for section, names in (("arrays", [None]), ("files", list(man["files"]))):
                for name in names:
                    assert read_artifact(cfg.results_dir, jid, man, section, name) is not None
        else:
            # not committed: the job is still the crashed run's, and nothing reads as a result
            assert row["state"] == "running" and row["artifacts"] is None and row["summary"] is None, point
            for path in ("result", "result/arrays", "result/trace"):
                r = client.get(f"/api/v1/jobs/{jid}/{path}")
                assert r.status_code == 409, (point, path, r.status_code)
            assert client.get(f"/api/v1/jobs/{jid}").json()["result"] is None
        # the next run of the job (a resubmission after the crash) completes it, equal to the
        # undisturbed result, and leaves one result folder with no temporary files
        outcome = execute_job(jid, cfg.database_url, str(cfg.results_dir))
        assert outcome == ("skipped" if point == "commit:after" else "succeeded"), (point, outcome)
        summary, arrays, trace = _result(client, jid)
        assert summary == ref_summary, point
        assert set(arrays) == set(ref_arrays) and all(
            np.array_equal(arrays[k], ref_arrays[k], equal_nan=arrays[k].dtype.kind == "f") for k in arrays
        ), point
        assert json.loads(trace) == json.loads(ref_trace), point
        folders = list((cfg.results_dir / jid).iterdir())
        assert [f.name for f in folders] == [crud.get_job(engine, jid)["artifacts"]["run"]], (point, folders)
        assert not list((cfg.results_dir / jid).rglob("*.tmp")), point


_WRITER = r"""
import sys
from swabsim.service import crud, db
url, job_id, run_id, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
eng = db.get_engine(url)
for k in range(n):
    assert crud.heartbeat(eng, job_id, run_id, progress=k / n, message=f"step {k}"), k
    if k % 10 == 0:
        crud.create_job(eng, "simulate", {"writer": job_id, "k": k})
print("ok")
"""


def test_sqlite_takes_concurrent_writer_processes(tmp_path):
    """Four processes, each with its own connection pool, write progress (and new jobs) as fast as
    they can while this process reads: no "database is locked", every write lands."""
    from swabsim.service import crud, db

    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    db.migrate(url)
    engine = db.get_engine(url)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    n = 200
    ids = []
    for i in range(4):
        row = crud.create_job(engine, "simulate", {"i": i})
        crud.claim_job(engine, row["id"], f"{i:032d}", f"w{i}")
        ids.append(row["id"])
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WRITER, url, jid, f"{i:032d}", str(n)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for i, jid in enumerate(ids)
    ]
    reads = 0
    while any(p.poll() is None for p in procs):
        crud.list_jobs(engine, limit=20)
        crud.counts_by_state(engine)
        reads += 1
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1].decode()[-2000:] for o in outs]
    assert reads > 0
    for jid in ids:
        row = crud.get_job(engine, jid)
        assert row["revision"] == 2 + n and row["message"] == f"step {n - 1}"
    _, total = crud.list_jobs(engine, limit=1)
    assert total == 4 + 4 * (n // 10)
