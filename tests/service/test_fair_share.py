"""Fair shares and priority (issue 16): interactive jobs go ahead of studies, study slots are shared
between tokens, and a simulate submitted behind another token's 100 queued optimisations starts
within seconds on a real Dask LocalCluster. "running" means a worker executes the job."""

from __future__ import annotations

import secrets
import time

from swabsim.service import crud
from swabsim.service.executor import INTERACTIVE_PRIORITY, STUDY_PRIORITY, Executor

from .conftest import app_client, make_config
from .utils.factories import simulate_body, wait_job

ALICE, BOB = secrets.token_urlsafe(18), secrets.token_urlsafe(18)
A, B = {"Authorization": f"Bearer {ALICE}"}, {"Authorization": f"Bearer {BOB}"}


class _Future:
    status = "finished"

    def __init__(self, key):
        self.key = key

    def add_done_callback(self, _fn):
        return None


class _RecordingClient:
    """What the dispatcher sends to Dask: (job id, priority), in order."""

    def __init__(self):
        self.sent: list[tuple[str, int]] = []
        self.placed: dict[str, list[str]] = {}

    def submit(self, _fn, job_id, *_args, key, priority, workers=None, allow_other_workers=False, **_kw):
        self.sent.append((job_id, priority))
        self.placed[job_id] = workers
        assert workers is None or allow_other_workers  # loose: a lost worker does not strand the job
        return _Future(key)


def test_dispatcher_orders_interactive_first_and_shares_study_slots(tmp_path):
    from swabsim.service import db

    cfg = make_config(tmp_path)
    db.migrate(cfg.database_url)
    ex = Executor(cfg, scheduler="tcp://127.0.0.1:9")
    ex.client = _RecordingClient()
    workers = ["tcp://127.0.0.1:1", "tcp://127.0.0.1:2", "tcp://127.0.0.1:3"]
    ex.worker_addresses = lambda: workers  # three workers: one kept for interactive jobs, two study slots
    eng = ex.engine
    a_studies = [crud.create_job(eng, "optimize", {}, owner="alice")["id"] for _ in range(5)]
    b_study = crud.create_job(eng, "sweep", {}, owner="bob")["id"]
    a_sims = [crud.create_job(eng, "simulate", {}, owner="alice")["id"] for _ in range(3)]
    b_sim = crud.create_job(eng, "simulate", {}, owner="bob")["id"]

    assert ex.dispatch() == 2 + 4
    sent = dict(ex.client.sent)
    # both study slots taken, one per token (bob's sweep was queued after alice's five optimisations)
    assert {j for j in sent if j in a_studies or j == b_study} == {a_studies[0], b_study}
    assert sent[a_studies[0]] == sent[b_study] == STUDY_PRIORITY
    # every interactive job is sent at once, above any study; a token's later ones rank lower, so
    # bob's first simulate goes ahead of alice's second and third
    assert [sent[j] for j in a_sims] == [
        INTERACTIVE_PRIORITY,
        INTERACTIVE_PRIORITY - 1,
        INTERACTIVE_PRIORITY - 2,
    ]
    assert sent[b_sim] == INTERACTIVE_PRIORITY > STUDY_PRIORITY
    # interactive jobs go to the first worker, studies' own tasks to the others
    assert all(ex.client.placed[j] == workers[:1] for j in a_sims + [b_sim])
    assert ex.client.placed[a_studies[0]] == ex.client.placed[b_study] == workers[1:]
    # nothing more until a slot frees; then alice's next study (bob has none left)
    assert ex.dispatch() == 0
    crud.fail_job(eng, b_study, "done (a stand-in for the worker's outcome)")
    ex._done(b_study, ex._futures[b_study])
    assert ex.dispatch() == 1 and ex.client.sent[-1] == (a_studies[1], STUDY_PRIORITY)
    # a cancelled queued study is settled by the store, never sent
    crud.request_cancel(eng, a_studies[2])
    crud.fail_job(eng, a_studies[0], "done")
    ex._done(a_studies[0], ex._futures[a_studies[0]])
    assert ex.dispatch() == 1 and ex.client.sent[-1] == (a_studies[3], STUDY_PRIORITY)
    assert crud.get_job(eng, a_studies[2])["state"] == "cancelled"


def _optimize(seed: int) -> dict:
    return {"anatomy": "bent_tube", "max_evaluations": 10, "time_limit": 1.0, "seed": seed, "starts": 1}


def test_simulate_starts_within_seconds_behind_100_optimisations(cluster, tmp_path):
    cfg = make_config(tmp_path, api_tokens=f"alice:{ALICE},bob:{BOB}", max_queued_per_token=150)
    with app_client(cfg, cluster.scheduler_address) as c:
        ids = []
        for i in range(100):
            r = c.post("/api/v1/jobs/optimize", json=_optimize(i), headers=A)
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        get_a = lambda j: c.get(f"/api/v1/jobs/{j}", headers=A).json()
        wait_job(get_a, ids[0], states=("running", "succeeded"), timeout=120)
        try:
            r = c.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.3), headers=B)
            assert r.status_code == 202, r.text
            sim = r.json()["id"]
            get_b = lambda j: c.get(f"/api/v1/jobs/{j}", headers=B).json()
            started = wait_job(get_b, sim, states=("running", "succeeded", "failed"), timeout=60)
            running_a = c.get("/api/v1/jobs", params={"state": "running"}, headers=A).json()["total"]
            queued_a = c.get("/api/v1/jobs", params={"state": "queued"}, headers=A).json()["total"]
            done = wait_job(get_b, sim, timeout=120)
            assert done["state"] == "succeeded", done
            assert done["queued_s"] < 5.0, done  # started within 5 s of its submission
            assert started["state"] in ("running", "succeeded")
            # truthful: one study slot (one worker), so at most one of alice's studies is running
            assert running_a <= 1 and queued_a >= 95, (running_a, queued_a)
            assert c.get(f"/api/v1/jobs/{sim}/result", headers=B).json()["steps"] > 0
        finally:
            for j in ids:
                c.post(f"/api/v1/jobs/{j}/cancel", headers=A)
            t_end = time.monotonic() + 60
            while crud.count_unfinished(c.app.state.swabsim.engine) and time.monotonic() < t_end:
                time.sleep(0.2)
        assert crud.count_unfinished(c.app.state.swabsim.engine) == 0
