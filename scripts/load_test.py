#!/usr/bin/env python3
"""Load: N concurrent clients (default 50) submit small simulations and poll ``GET /jobs/{id}`` for
a fixed time (default 60 s) against ``swabsim serve`` on loopback, with a bearer token configured.

Each client loops: ``POST /jobs/simulate`` (bent tube, seeded random force and time limit), then
``GET /jobs/{id}`` every ``--poll`` seconds until the job is terminal. A sampler reads how many jobs
are running, so that the latency of ``GET /jobs/{id}`` is reported for the moments the worker pool
is busy (every worker running a job). After the deadline no new job is submitted and the clients
wait for their last one. Printed as one JSON document:

- requests, errors (transport errors and any status other than 202 / 200), 5xx;
- p50 / p95 / p99 / max of ``GET /jobs/{id}`` while the pool is busy (goal p95 < 100 ms), and of
  ``POST /jobs/simulate``;
- jobs submitted, their terminal states, how many are in the store (no job lost or duplicated);
- whether the token appears in the server's log (it must not).

    .venv/bin/python scripts/load_test.py                      # 50 clients, 60 s, 2 workers
    .venv/bin/python scripts/load_test.py --clients 100 --duration 120 --workers 2
    .venv/bin/python scripts/load_test.py --url http://127.0.0.1:8000 --token ...   # an existing server

The bounded version in the suite is ``tests/reliability/test_load.py``; the figures of the full run
are in docs/reliability.md.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import random
import secrets
import statistics
import sys
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reliability_harness import (
    BENT_TUBE_END,
    TERMINAL,
    auth_headers,
    log_stderr,
    make_workdir,
    prepare_workdir,
    print_report,
    start_api,
    start_cluster,
    submit_jobs,
)

__all__ = ["percentile", "run", "run_load"]


def percentile(xs: list[float], q: float) -> float | None:
    """The q-th percentile (0-100) by linear interpolation; None for no data."""
    if not xs:
        return None
    xs = sorted(xs)
    k = (len(xs) - 1) * q / 100.0
    lo, hi = int(k), min(int(k) + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def _ms(xs: list[float]) -> dict:
    return {
        "n": len(xs),
        "p50_ms": round(1000 * percentile(xs, 50), 1) if xs else None,
        "p95_ms": round(1000 * percentile(xs, 95), 1) if xs else None,
        "p99_ms": round(1000 * percentile(xs, 99), 1) if xs else None,
        "max_ms": round(1000 * max(xs), 1) if xs else None,
        "mean_ms": round(1000 * statistics.fmean(xs), 1) if xs else None,
    }


def job_body(rng: random.Random) -> dict:
    """A small simulation on the bent tube (about 10-60 ms of physics)."""
    return {
        "anatomy": "bent_tube",
        "start": [0.0, 0.0, 0.0],
        "end": BENT_TUBE_END,
        "force": round(rng.uniform(0.01, 0.12), 4),
        "time_limit": round(rng.uniform(0.05, 0.3), 3),
        "nodes": 11,
    }


async def run_load(
    url: str,
    token: str | None,
    clients: int = 50,
    duration: float = 60.0,
    poll_s: float = 0.2,
    n_workers: int = 2,
    seed: int = 0,
    drain_timeout: float = 300.0,
) -> dict:
    """Drive the load against ``url``; returns the figures (see the module docstring)."""
    headers = auth_headers(token)
    get_busy: list[float] = []
    get_all: list[float] = []
    post_lat: list[float] = []
    errors: collections.Counter = collections.Counter()
    statuses: collections.Counter = collections.Counter()
    submitted: list[str] = []
    final: dict[str, str] = {}
    running = {"n": 0, "busy_samples": 0, "samples": 0}
    t_start = time.monotonic()
    deadline = t_start + duration
    stop_sampler = asyncio.Event()

    async def sampler():
        async with httpx.AsyncClient(base_url=url, timeout=30) as c:
            while not stop_sampler.is_set():
                try:
                    r = await c.get("/api/v1/jobs", params={"state": "running", "limit": 1})
                    running["n"] = r.json()["total"]
                    running["samples"] += 1
                    running["busy_samples"] += running["n"] >= n_workers
                except (httpx.HTTPError, ValueError, KeyError) as exc:
                    errors[f"sampler {type(exc).__name__}"] += 1
                await asyncio.sleep(0.25)

    async def client(k: int):
        rng = random.Random(seed * 1000 + k)
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60) as c:
            await asyncio.sleep(rng.uniform(0, min(1.0, duration / 10)))  # stagger the start
            while time.monotonic() < deadline:
                t0 = time.perf_counter()
                try:
                    r = await c.post("/api/v1/jobs/simulate", json=job_body(rng))
                except httpx.HTTPError as exc:
                    errors[f"POST {type(exc).__name__}"] += 1
                    continue
                post_lat.append(time.perf_counter() - t0)
                statuses[f"POST {r.status_code}"] += 1
                if r.status_code != 202:
                    errors[f"POST {r.status_code}"] += 1
                    continue
                jid = r.json()["id"]
                submitted.append(jid)
                while True:
                    await asyncio.sleep(poll_s * rng.uniform(0.8, 1.2))
                    busy = running["n"] >= n_workers
                    t0 = time.perf_counter()
                    try:
                        g = await c.get(f"/api/v1/jobs/{jid}")
                    except httpx.HTTPError as exc:
                        errors[f"GET {type(exc).__name__}"] += 1
                        if time.monotonic() > deadline + drain_timeout:
                            break
                        continue
                    dt = time.perf_counter() - t0
                    statuses[f"GET {g.status_code}"] += 1
                    if g.status_code != 200:
                        errors[f"GET {g.status_code}"] += 1
                        break
                    get_all.append(dt)
                    if busy:
                        get_busy.append(dt)
                    state = g.json()["state"]
                    if state in TERMINAL:
                        final[jid] = state
                        break
                    if time.monotonic() > deadline + drain_timeout:
                        final[jid] = "timeout"
                        break

    sampler_task = asyncio.create_task(sampler())
    await asyncio.gather(*(client(k) for k in range(clients)))
    t_load = time.monotonic() - t_start
    stop_sampler.set()
    await sampler_task

    async with httpx.AsyncClient(base_url=url, timeout=60) as c:
        listing = (await c.get("/api/v1/jobs", params={"limit": 1})).json()
    return {
        "clients": clients,
        "duration_s": duration,
        "wall_s": round(t_load, 1),
        "poll_s": poll_s,
        "workers": n_workers,
        "requests": sum(statuses.values()),
        "errors": sum(errors.values()),
        "error_kinds": dict(errors),
        "statuses": dict(statuses),
        "server_errors": sum(v for k, v in statuses.items() if k.split()[1].startswith("5")),
        "get_job_busy": _ms(get_busy),
        "get_job_all": _ms(get_all),
        "post_simulate": _ms(post_lat),
        "pool_busy_fraction": round(running["busy_samples"] / max(1, running["samples"]), 3),
        "jobs_submitted": len(submitted),
        "jobs_distinct": len(set(submitted)),
        "jobs_in_store": listing["total"],
        "terminal_states": dict(collections.Counter(final.values())),
        "jobs_per_s": round(len(submitted) / t_load, 2),
    }


def run(
    workdir: Path,
    clients: int = 50,
    duration: float = 60.0,
    poll_s: float = 0.2,
    n_workers: int = 2,
    seed: int = 0,
    external: bool = False,
    database_url: str | None = None,
    log=print,
) -> dict:
    """Start ``swabsim serve`` on a fresh store with a token (with its own LocalCluster of
    ``n_workers``, or with ``external`` against a separate ``dask scheduler`` and ``dask worker``
    processes, as in docker-compose.yml; ``database_url``: the job store, default SQLite in the
    data folder), drive the load, read ``/metrics``, stop the server, and check its log (and the
    workers') for the token."""
    data, logs, env = prepare_workdir(workdir)
    token = secrets.token_urlsafe(32)
    env["SWABSIM_DATABASE_URL"] = database_url or ""
    others = []
    try:
        if external:
            sched, addr, workers = start_cluster(logs, data, n_workers, env=env)
            others = [sched, *workers]
            api, url = start_api(logs, data, scheduler=addr, token=token, env=env)
        else:
            api, url = start_api(logs, data, workers=n_workers, token=token, env=env)
    except BaseException:
        for p in others:
            p.kill()
        raise
    try:
        # warm the workers (first simulation in a process loads the compiled kernels)
        warm = [("simulate", job_body(random.Random(i))) for i in range(2 * n_workers)]
        ids = submit_jobs(url, token, warm, timeout=120)
        with httpx.Client(base_url=url, headers=auth_headers(token), timeout=120) as c:
            for jid in ids:
                while c.get(f"/api/v1/jobs/{jid}").json()["state"] not in TERMINAL:
                    time.sleep(0.1)
        log(f"server up at {url}; {clients} clients for {duration} s")
        rep = asyncio.run(run_load(url, token, clients, duration, poll_s, n_workers, seed))
        # what a careless server could log: a wrong token, the token where it does not belong
        with httpx.Client(base_url=url, timeout=30) as c:
            c.post("/api/v1/jobs/simulate", json={}, headers={"Authorization": f"Bearer {token}x"})
            c.post("/api/v1/jobs/simulate", json={}, headers={"Authorization": token})
            c.get(f"/api/v1/jobs/{token}")
            c.post(
                "/api/v1/jobs/simulate",
                json={**job_body(random.Random(0)), "anatomy": token[:60]},
                headers=auth_headers(token),
            )
        rep["store_jobs_before_load"] = len(ids)
        rep["metrics"] = _metrics(url)
    finally:
        rc = api.stop()
        for p in others:
            p.stop(timeout=10)
    text = api.log() + "".join(p.log() for p in others)
    rep["topology"] = "external scheduler and workers" if external else "LocalCluster in the API process"
    rep["database"] = "postgresql" if database_url and database_url.startswith("postgres") else "sqlite"
    rep["server_exit_code"] = rc
    rep["token_in_server_log"] = token in text or token[:60] in text
    rep["server_log_lines"] = text.count("\n")
    return rep


def _metrics(url: str) -> dict:
    """The figures of ``GET /metrics`` the checks use."""
    from prometheus_client.parser import text_string_to_metric_families

    text = httpx.get(f"{url}/metrics", timeout=30).text
    fams = {f.name: f for f in text_string_to_metric_families(text)}
    jobs = {f"{s.labels['kind']}/{s.labels['state']}": s.value for s in fams["swabsim_jobs"].samples}
    counts = [s.value for s in fams["swabsim_job_duration_seconds"].samples if s.name.endswith("_count")]
    return {
        "workers": fams["swabsim_workers"].samples[0].value,
        "jobs": jobs,
        "durations_counted": sum(counts),
        "steps_per_second": round(fams["swabsim_simulation_steps_per_second"].samples[0].value),
    }


def ok(rep: dict) -> bool:
    return (
        rep["errors"] == 0
        and rep["server_errors"] == 0
        and not rep["token_in_server_log"]
        and rep["jobs_distinct"] == rep["jobs_submitted"]
        and rep["jobs_in_store"] == rep["jobs_submitted"] + rep.get("store_jobs_before_load", 0)
        and set(rep["terminal_states"]) <= {"succeeded"}
        and sum(rep["terminal_states"].values()) == rep["jobs_submitted"]
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of submitting")
    ap.add_argument("--poll", type=float, default=0.2, help="seconds between a client's polls")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--external",
        action="store_true",
        help="a separate dask scheduler and workers (as in docker-compose.yml)",
    )
    ap.add_argument("--database-url", default=None, help="job store of the started server (default SQLite)")
    ap.add_argument("--url", default=None, help="an existing server (default: start one)")
    ap.add_argument("--token", default=None, help="its SWABSIM_API_TOKEN (with --url)")
    ap.add_argument("--workdir", default=None)
    args = ap.parse_args(argv)
    if args.url:
        rep = asyncio.run(
            run_load(args.url, args.token, args.clients, args.duration, args.poll, args.workers, args.seed)
        )
        print(json.dumps(rep, indent=1))
        return 0 if rep["errors"] == 0 else 1
    workdir = make_workdir(args.workdir, "swabsim-load-")
    rep = run(
        workdir,
        clients=args.clients,
        duration=args.duration,
        poll_s=args.poll,
        n_workers=args.workers,
        seed=args.seed,
        external=args.external,
        database_url=args.database_url,
        log=log_stderr,
    )
    return print_report(rep, workdir, ok)


if __name__ == "__main__":
    sys.exit(main())
