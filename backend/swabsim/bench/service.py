"""Service benchmark rows: the API's overhead on one simulation, GET /jobs/{id} latency while the
worker pool is busy, submit latency while 200 jobs are queued, and a simulate's latency behind
another token's 100 queued optimisations. Each starts ``swabsim serve --no-viewer`` on a free
loopback port with a fresh data folder (sharing this process's cache folder, so both sides run
warm)."""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

import httpx

from ..anatomy import get_anatomy
from ..service.client import Client
from ..settings import get_settings
from ..studies.runner import run_job
from . import row

__all__ = [
    "api_overhead_ratio",
    "get_job_p95_ms",
    "interactive_latency_under_load_s",
    "submit_p95_ms_under_load",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _server(workers: int = 1, env_extra: dict | None = None):
    data = tempfile.mkdtemp(prefix="swabsim-bench-")
    port = _free_port()
    env = {
        **os.environ,
        "SWABSIM_DATA_DIR": data,
        "SWABSIM_CACHE_DIR": str(get_settings().resolved_cache_dir),
        "SWABSIM_LOG_LEVEL": "WARNING",
    }
    for k in ("SWABSIM_DATABASE_URL", "SWABSIM_DASK_SCHEDULER", "SWABSIM_API_TOKEN", "SWABSIM_API_TOKENS"):
        env.pop(k, None)
    env.update(env_extra or {})
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swabsim",
            "serve",
            "--no-viewer",
            "--workers",
            str(workers),
            "--port",
            str(port),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        t_end = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"swabsim serve exited with {proc.returncode}")
            try:
                if httpx.get(url + "/ready", timeout=5).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > t_end:
                raise RuntimeError("swabsim serve did not become ready in 120 s")
            time.sleep(0.2)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # stray worker processes, if any


def _simulate_params(quick: bool) -> dict:
    end = [float(x) for x in get_anatomy("bent_tube").target_ellipse.center]
    return {
        "anatomy": "bent_tube",
        "start": [0.0, 0.0, 0.0],
        "end": end,
        "force": 0.05,
        "time_limit": 2.0 if quick else 7.0,
    }


@row("api_overhead_ratio", unit="x", goal=1.5)
def api_overhead_ratio(quick: bool) -> dict:
    """Wall time of submit + wait through the API over ``run_job("simulate", ...)`` in-process, same
    parameters, both warm; medians of 3 (quick) or 9 interleaved runs each."""
    params = _simulate_params(quick)
    reps = 3 if quick else 9
    with _server() as url, Client(url) as c:
        c.wait(c.submit("simulate", **params), timeout=300)  # warm the worker (imports, propagators)
        run_job("simulate", params)  # warm this process
        api_s, direct_s = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            job = c.wait(c.submit("simulate", **params), timeout=300)
            c.result(job["id"])
            api_s.append(time.perf_counter() - t0)
            assert job["state"] == "succeeded", job
            t0 = time.perf_counter()
            run_job("simulate", params)
            direct_s.append(time.perf_counter() - t0)
    api, direct = statistics.median(api_s), statistics.median(direct_s)
    return {
        "value": api / direct,
        "api_s": round(api, 4),
        "direct_s": round(direct, 4),
        "repeats": reps,
        "time_limit_s": params["time_limit"],
    }


@row("get_job_p95_ms", unit="ms", goal=100.0)
def get_job_p95_ms(quick: bool) -> dict:
    """GET /api/v1/jobs/{id} latency from one client while the only worker runs simulations (and
    writes progress); p95, with p50 reported too."""
    n = 200 if quick else 1000
    busy = {
        **_simulate_params(quick),
        "anatomy": "halfspace",
        "end": [0.06, 0.0, 0.0],
        "time_limit": 60.0,
        "nodes": 61,
    }
    with _server() as url, Client(url) as c:
        ids = [c.submit("simulate", **busy) for _ in range(3)]
        t_end = time.monotonic() + 120
        while c.get(ids[0])["state"] != "running":
            if time.monotonic() > t_end:
                raise RuntimeError("the busy job did not start")
            time.sleep(0.05)
        lat = []
        with httpx.Client(base_url=url) as h:
            for i in range(n):
                t0 = time.perf_counter()
                r = h.get(f"/api/v1/jobs/{ids[i % len(ids)]}")
                lat.append((time.perf_counter() - t0) * 1e3)
                r.raise_for_status()
        busy_at_end = c.get(ids[0])["state"] == "running"
        for j in ids:
            c.cancel(j)
    lat.sort()
    p95 = lat[min(len(lat) - 1, round(0.95 * (len(lat) - 1)))]
    return {
        "value": p95,
        "p50_ms": round(statistics.median(lat), 3),
        "requests": n,
        "pool_busy_throughout": busy_at_end,
    }


def _optimize_params(seed: int) -> dict:
    """A small optimisation that keeps a worker busy for seconds (a study: it waits for a slot)."""
    return {"anatomy": "bent_tube", "max_evaluations": 10, "time_limit": 2.0, "seed": seed}


def _p(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q * (len(v) - 1)))]


@row("submit_p95_ms_under_load", unit="ms", goal=200.0)
def submit_p95_ms_under_load(quick: bool) -> dict:
    """POST /api/v1/jobs/simulate latency (p95, one client) while 200 optimisations are queued on a
    two-worker service (two of them running); p50 and the queue length are reported too."""
    n = 40 if quick else 200
    env = {"SWABSIM_MAX_QUEUED_PER_TOKEN": "2000", "SWABSIM_MAX_QUEUED": "4000"}
    sim = {**_simulate_params(True), "time_limit": 0.2}
    with _server(workers=2, env_extra=env) as url, httpx.Client(base_url=url, timeout=60) as h:
        ids = []
        for i in range(200):
            r = h.post("/api/v1/jobs/optimize", json=_optimize_params(i))
            r.raise_for_status()
            ids.append(r.json()["id"])
        queued = h.get("/api/v1/jobs", params={"state": "queued", "limit": 1}).json()["total"]
        lat, sims = [], []
        for _ in range(n):
            t0 = time.perf_counter()
            r = h.post("/api/v1/jobs/simulate", json=sim)
            lat.append((time.perf_counter() - t0) * 1e3)
            r.raise_for_status()
            sims.append(r.json()["id"])
        queued_after = h.get("/api/v1/jobs", params={"state": "queued", "limit": 1}).json()["total"]
        running = h.get("/api/v1/jobs", params={"state": "running", "limit": 1}).json()["total"]
        for j in ids + sims:
            h.post(f"/api/v1/jobs/{j}/cancel")
    return {
        "value": _p(lat, 0.95),
        "p50_ms": round(statistics.median(lat), 2),
        "max_ms": round(max(lat), 2),
        "requests": n,
        "queued_before": queued,
        "queued_after": queued_after,
        "running_after": running,
    }


@row("interactive_latency_under_load_s", unit="x", goal=2.0)
def interactive_latency_under_load_s(quick: bool) -> dict:
    """Token B's simulate, submit to result, while token A's 100 optimisations are queued (one of
    them running on each of the two workers), over the same simulate on the idle service; medians
    of 3 (quick) or 7 runs."""
    ta, tb = secrets.token_urlsafe(24), secrets.token_urlsafe(24)
    env = {"SWABSIM_API_TOKENS": f"alice:{ta},bob:{tb}", "SWABSIM_MAX_QUEUED_PER_TOKEN": "500"}
    sim = {**_simulate_params(True), "time_limit": 1.0}
    reps = 3 if quick else 7

    def one(c) -> float:
        t0 = time.perf_counter()
        job = c.wait(c.submit("simulate", **sim), timeout=300)
        assert job["state"] == "succeeded", job
        c.result(job["id"])
        return time.perf_counter() - t0

    with _server(workers=2, env_extra=env) as url, Client(url, token=ta) as a, Client(url, token=tb) as b:
        one(b)  # warm both workers' imports and propagators
        one(b)
        idle = [one(b) for _ in range(reps)]
        ids = [a.submit("optimize", **_optimize_params(i)) for i in range(100)]
        t_end = time.monotonic() + 120
        while a.jobs(state="running")["total"] < 1:
            if time.monotonic() > t_end:
                raise RuntimeError("no optimisation started")
            time.sleep(0.1)
        loaded = [one(b) for _ in range(reps)]
        running_a = a.jobs(state="running")["total"]
        queued_a = a.jobs(state="queued")["total"]
        for j in ids:
            a.cancel(j)
    li, ll = statistics.median(idle), statistics.median(loaded)
    return {
        "value": ll / li,
        "idle_s": round(li, 4),
        "loaded_s": round(ll, 4),
        "loaded_max_s": round(max(loaded), 4),
        "repeats": reps,
        "a_running": running_a,
        "a_queued": queued_a,
    }
