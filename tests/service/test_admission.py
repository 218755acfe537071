"""Admission control (issue 16): the cost estimate recorded with each job and its limit (422 naming
the field), the queue limits per token and overall (429 with Retry-After, nothing stored), and
named tokens (each sees and cancels only its own jobs). No worker is needed: the app has no
reachable scheduler, so everything admitted stays queued."""

from __future__ import annotations

import secrets
import threading

import pytest
from fastapi.testclient import TestClient
from swabsim.service.admission import DEFAULT_MAX_JOB_COST, estimate_cost
from swabsim.service.core.config import load_config, parse_tokens
from swabsim.settings import Settings

from .utils.factories import simulate_body

ALICE, BOB = secrets.token_urlsafe(18), secrets.token_urlsafe(18)


def _auth(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def _app(tmp_path, **kw):
    from swabsim.service.main import create_app

    data = tmp_path / "data"
    cfg = load_config(
        Settings(data_dir=data), database_url=f"sqlite:///{data / 'swabsim.db'}", dask_scheduler=None, **kw
    )
    return TestClient(create_app(cfg, scheduler="tcp://127.0.0.1:9"))


def _stored(app) -> int:
    from swabsim.service import crud

    return crud.list_jobs(app.app.state.swabsim.engine, limit=1)[1]


SWEEP = {"anatomy": "bent_tube", "samples": 40, "time_limit": 0.2, "bins": 2, "seed": 1}


# --- the estimate: a pure function of (kind, parameters) ---
def test_cost_of_each_kind():
    from swabsim.studies.params import (
        OptimizeParams,
        PerturbParams,
        SimulateParams,
        SpansParams,
        SweepParams,
    )

    sim = SimulateParams(start=(0, 0, 0), end=(0.1, 0, 0), force=0.05)
    assert estimate_cost("simulate", sim).to_json() == {
        "insertions": 1,
        "steps": 7000,
        "insertion_steps": 7000,
    }
    sim = SimulateParams(start=(0, 0, 0), end=(0.1, 0, 0), force=0.05, time_limit=0.5, dt=2e-4)
    assert (estimate_cost("simulate", sim).insertions, estimate_cost("simulate", sim).steps) == (1, 2500)
    assert estimate_cost("sweep", SweepParams()).total == 4000 * 7000  # the README's 4000-sample sweep
    # a push up to 1 N runs at dt / 5 (max_step_travel 0.25 swab radii a step): five times the steps
    assert estimate_cost("sweep", SweepParams(force_max=1.0)).total == 4000 * 7000 * 5
    assert estimate_cost("sweep", SweepParams(force_max=1.0, max_step_travel=0)).total == 4000 * 7000
    # the mucosa preset's default travel is 0.125 radii: ten sub-steps at 1 N
    assert estimate_cost("sweep", SweepParams(force_max=1.0, tissue="mucosa")).total == 4000 * 7000 * 10
    opt = OptimizeParams(forces=[0.02, 0.05], starts=3, max_evaluations=10, time_limit=0.5)
    assert estimate_cost("optimize", opt).to_json() == {
        "insertions": 2 * 3 * 10,
        "steps": 500,
        "insertion_steps": 30_000,
    }
    # perturbation without a centre optimises first (300 evaluations) and adds the centre line
    pert = PerturbParams(grid=3, modes=["rotate_start", "translate"], time_limit=1.0)
    assert estimate_cost("perturb", pert).insertions == 2 * 9 + 1 + 300
    spans = SpansParams(samples=50, optimized=[{"start": (0, 0, 0), "end": (0.1, 0, 0)}] * 2)
    assert estimate_cost("spans", spans).insertions == 52
    # a dict gives the same as the model; defaults fit under the default limit, a 100k sweep does not
    assert estimate_cost("sweep", SweepParams().model_dump()) == estimate_cost("sweep", SweepParams())
    assert estimate_cost("perturb", PerturbParams()).total < DEFAULT_MAX_JOB_COST
    assert estimate_cost("sweep", SweepParams(samples=100_000)).total > DEFAULT_MAX_JOB_COST


def test_cost_is_recorded_and_a_large_job_refused(tmp_path):
    with _app(tmp_path) as c:
        r = c.post("/api/v1/jobs/sweep", json=SWEEP)
        assert r.status_code == 202, r.text
        assert r.json()["cost"] == {"insertions": 40, "steps": 200, "insertion_steps": 8000}
        assert c.get(f"/api/v1/jobs/{r.json()['id']}").json()["cost"]["insertion_steps"] == 8000
        assert _stored(c) == 1

        r = c.post("/api/v1/jobs/sweep", json={**SWEEP, "samples": 100_000, "time_limit": 7.0})
        assert r.status_code == 422
        msg = r.json()["message"]
        assert msg.startswith("samples: ") and "SWABSIM_MAX_JOB_COST=2e+08" in msg, msg
        assert "100000 insertions x 7000 steps" in msg and "samples <= 28571 fits" in msg, msg
        assert r.json()["detail"][0]["loc"] == ["body", "samples"]
        # optimisation: the field furthest above its default is named
        r = c.post(
            "/api/v1/jobs/optimize", json={"anatomy": "bent_tube", "starts": 64, "max_evaluations": 5000}
        )
        assert r.status_code == 422 and r.json()["message"].startswith("starts: "), r.json()
        assert _stored(c) == 1  # nothing stored by the refusals


def test_a_long_simulation_names_the_time_step(tmp_path):
    with _app(tmp_path, max_job_cost=20_000) as c:
        r = c.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=2.0, dt=1e-5))
        assert r.status_code == 422, r.text
        msg = r.json()["message"]
        assert msg.startswith("dt: ") and "200000 steps" in msg and "dt >= 0.0001 s fits" in msg, msg
        r = c.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=60.0, dt=2e-3))
        assert r.status_code == 422 and r.json()["message"].startswith("time_limit: "), r.json()
        assert "time_limit <= 40 s fits" in r.json()["message"], r.json()
        assert c.post("/api/v1/jobs/simulate", json=simulate_body(time_limit=0.5)).status_code == 202
        assert _stored(c) == 1


# --- the bounded queue ---
def test_queue_limits_per_token_and_overall(tmp_path):
    tokens = f"alice:{ALICE},bob:{BOB}"
    with _app(tmp_path, api_tokens=tokens, max_queued_per_token=3, max_queued=5) as c:
        body = simulate_body()
        for _ in range(3):
            assert c.post("/api/v1/jobs/simulate", json=body, headers=_auth(ALICE)).status_code == 202
        r = c.post("/api/v1/jobs/sweep", json=SWEEP, headers=_auth(ALICE))
        assert r.status_code == 429 and r.headers["retry-after"] == "10", r.text
        assert "SWABSIM_MAX_QUEUED_PER_TOKEN=3" in r.json()["detail"] and "'alice'" in r.json()["detail"]
        assert _stored(c) == 3
        # bob has his own quota until the service-wide limit
        assert c.post("/api/v1/jobs/simulate", json=body, headers=_auth(BOB)).status_code == 202
        assert c.post("/api/v1/jobs/simulate", json=body, headers=_auth(BOB)).status_code == 202
        r = c.post("/api/v1/jobs/simulate", json=body, headers=_auth(BOB))
        assert r.status_code == 429 and "SWABSIM_MAX_QUEUED=5" in r.json()["detail"], r.text
        assert int(r.headers["retry-after"]) > 0 and _stored(c) == 5
        # a finished (cancelled) job frees its place
        first = c.get("/api/v1/jobs", headers=_auth(ALICE)).json()["items"][0]["id"]
        assert c.post(f"/api/v1/jobs/{first}/cancel", headers=_auth(ALICE)).json()["state"] == "cancelled"
        assert c.post("/api/v1/jobs/simulate", json=body, headers=_auth(BOB)).status_code == 202
        assert _stored(c) == 6


def test_concurrent_submits_never_overshoot(tmp_path):
    with _app(tmp_path, max_queued_per_token=7, max_queued=100) as c:
        codes: list[int] = []

        def post():
            for _ in range(5):
                codes.append(c.post("/api/v1/jobs/sweep", json=SWEEP).status_code)

        threads = [threading.Thread(target=post) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(set(codes)) == [202, 429] and codes.count(202) == 7
        assert _stored(c) == 7


# --- named tokens ---
def test_parse_tokens():
    assert parse_tokens(f" alice:{ALICE} , bob:{BOB},") == (("alice", ALICE), ("bob", BOB))
    for bad, word in (
        ("alice", "name:token"),
        (f"al ice:{ALICE}", "name:token"),
        ("alice:short", "placeholder or short"),
        (f"alice:{ALICE},alice:{BOB}", "given twice"),
        (f"alice:{ALICE},bob:{ALICE}", "given twice"),
    ):
        with pytest.raises(ValueError, match=word):
            parse_tokens(bad)


def test_each_token_sees_and_cancels_only_its_own_jobs(tmp_path):
    with _app(tmp_path, api_tokens=f"alice:{ALICE},bob:{BOB}") as c:
        a = c.post("/api/v1/jobs/simulate", json=simulate_body(), headers=_auth(ALICE)).json()
        b = c.post("/api/v1/jobs/sweep", json=SWEEP, headers=_auth(BOB)).json()
        assert a["owner"] == "alice" and b["owner"] == "bob"
        la = c.get("/api/v1/jobs", headers=_auth(ALICE)).json()
        assert [j["id"] for j in la["items"]] == [a["id"]] and la["total"] == 1
        assert [j["id"] for j in c.get("/api/v1/jobs", headers=_auth(BOB)).json()["items"]] == [b["id"]]
        # another token's job does not exist for you: read, result, events, cancel
        for path in ("", "/result", "/events"):
            assert c.get(f"/api/v1/jobs/{a['id']}{path}", headers=_auth(BOB)).status_code == 404, path
        assert c.post(f"/api/v1/jobs/{a['id']}/cancel", headers=_auth(BOB)).status_code == 404
        assert c.get(f"/api/v1/jobs/{a['id']}", headers=_auth(ALICE)).json()["state"] == "queued"
        assert c.post(f"/api/v1/jobs/{a['id']}/cancel", headers=_auth(ALICE)).json()["state"] == "cancelled"
        # job routes need a token, reads too; other reads stay open; a wrong token is refused
        assert c.get("/api/v1/jobs").status_code == 401
        assert c.get(f"/api/v1/jobs/{b['id']}").status_code == 401
        assert c.get("/api/v1/jobs", headers=_auth("x" * 24)).status_code == 401
        assert c.get("/api/v1/anatomies").status_code == 200
        assert c.post("/api/v1/jobs/simulate", json=simulate_body()).status_code == 401
        assert _stored(c) == 2


def test_single_token_mode_still_sees_everything(tmp_path):
    with _app(tmp_path, api_token=ALICE) as c:
        j = c.post("/api/v1/jobs/simulate", json=simulate_body(), headers=_auth(ALICE)).json()
        assert j["owner"] == "default"
        assert c.get("/api/v1/jobs").json()["total"] == 1  # reads stay open
        assert c.get(f"/api/v1/jobs/{j['id']}").status_code == 200
        assert c.post("/api/v1/jobs/simulate", json=simulate_body()).status_code == 401


def test_no_token_mode(tmp_path):
    with _app(tmp_path) as c:
        j = c.post("/api/v1/jobs/simulate", json=simulate_body()).json()
        assert j["owner"] is None and j["cost"]["steps"] == 500
        assert c.get("/api/v1/jobs").json()["total"] == 1
        assert c.post("/api/v1/jobs/0/cancel").status_code == 404
