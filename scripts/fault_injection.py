#!/usr/bin/env python3
"""Fault injection: mixed small jobs with fixed seeds on a service on loopback (``swabsim serve``
against an external ``dask scheduler`` with ``dask worker`` processes). The jobs run once
undisturbed (the reference), then are submitted again while Dask worker processes and the API
process are SIGKILLed at random (seeded) moments, the API being restarted each time.

Checks, and prints as one JSON document:
- every job reaches a terminal state, and the store holds exactly the jobs submitted (none lost);
- none is duplicated: each job is committed once (one ``job succeeded`` record in the worker logs)
  and keeps one result folder, the one its manifest names;
- every succeeded result (summary and arrays without timing fields, figures, files) equals the
  undisturbed run's, bit for bit.

    .venv/bin/python scripts/fault_injection.py                  # 50 jobs, 8 worker kills, 3 API kills
    .venv/bin/python scripts/fault_injection.py --jobs 100 --worker-kills 20 --api-kills 6 --seed 7

The bounded version in the suite is ``tests/reliability/test_fault_injection.py``; measured figures
are in docs/reliability.md.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import signal
import sys
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reliability_harness import (
    TERMINAL,
    diff_results,
    fetch_result,
    log_stderr,
    make_workdir,
    mixed_jobs,
    prepare_workdir,
    print_report,
    start_api,
    start_cluster,
    submit_jobs,
    worker_pids,
)
from swabsim.service.db import get_engine

__all__ = ["ok", "run"]


def _records(url: str, ids: list[str]) -> dict[str, dict] | None:
    """id -> job record of ``ids``, or None while the API is down."""
    want = set(ids)
    try:
        r = httpx.get(f"{url}/api/v1/jobs", params={"limit": 500}, timeout=10)
        r.raise_for_status()
    except httpx.HTTPError:
        return None
    return {j["id"]: j for j in r.json()["items"] if j["id"] in want}


def _store_terminal(engine, ids: list[str]) -> bool:
    """Every job of ``ids`` terminal, read from the store itself (works while the API is down)."""
    from sqlalchemy import func, select
    from swabsim.service.models import TERMINAL_STATES, jobs

    with engine.connect() as conn:
        n = conn.execute(
            select(func.count())
            .select_from(jobs)
            .where(jobs.c.id.in_(ids), jobs.c.state.in_(TERMINAL_STATES))
        ).scalar()
    return n == len(ids)


def _all_terminal(st: dict | None, ids: list[str]) -> bool:
    return st is not None and len(st) == len(ids) and all(j["state"] in TERMINAL for j in st.values())


def _wait_terminal(get_url, ids, timeout: float) -> dict:
    t_end = time.monotonic() + timeout
    while True:
        st = _records(get_url(), ids)
        if _all_terminal(st, ids):
            return st
        if time.monotonic() > t_end:
            left = {i: j["state"] for i, j in (st or {}).items() if j["state"] not in TERMINAL}
            raise RuntimeError(f"jobs not terminal after {timeout} s: {left}")
        time.sleep(0.25)


def run(
    workdir: Path,
    n_jobs: int = 50,
    seed: int = 0,
    worker_kills: int = 8,
    api_kills: int = 3,
    n_workers: int = 2,
    window_s: float | None = None,
    api_down_s: tuple[float, float] = (0.2, 2.0),
    timeout: float = 900.0,
    token: str | None = None,
    allowed_failures: int = 20,
    log=print,
) -> dict:
    """Run the experiment with its data folder, cache and logs in ``workdir``; returns the report.

    ``window_s``: the faults happen at uniformly random (seeded) moments in the first ``window_s``
    seconds after the resubmission; default 80 % of the undisturbed run's duration, so that they
    land while jobs run on any machine. A fault finding every job terminal is skipped (counted)."""
    data, logs, env = prepare_workdir(workdir)  # the service's own cache: the same for both runs
    jobs = mixed_jobs(n_jobs, seed)
    rng = random.Random(seed)
    procs = []
    api = None
    report: dict = {"jobs": n_jobs, "seed": seed, "workers": n_workers, "allowed_failures": allowed_failures}
    try:
        sched, addr, workers = start_cluster(
            logs, data, n_workers, env=env, allowed_failures=allowed_failures, wait=True
        )
        procs += [sched, *workers]
        api, url = start_api(logs, data, scheduler=addr, token=token, env=env)
        port = int(url.rsplit(":", 1)[1])

        # 1. undisturbed
        t0 = time.perf_counter()
        ref_ids = submit_jobs(url, token, jobs)
        ref_st = _wait_terminal(lambda: url, ref_ids, timeout)
        report["undisturbed_s"] = round(time.perf_counter() - t0, 1)
        report["undisturbed_states"] = dict(collections.Counter(j["state"] for j in ref_st.values()))
        with httpx.Client(base_url=url, timeout=60) as c:
            reference = [
                fetch_result(c, ref_st[i]) if ref_st[i]["state"] == "succeeded" else None for i in ref_ids
            ]
        log(f"undisturbed: {n_jobs} jobs in {report['undisturbed_s']} s: {report['undisturbed_states']}")

        # 2. the same jobs, with faults at seeded moments spread over most of the time the
        # undisturbed run took (the API restarts in the background, so worker kills go on while
        # it is down)
        t0 = time.perf_counter()
        ids = submit_jobs(url, token, jobs)
        window = window_s if window_s is not None else max(3.0, 0.8 * report["undisturbed_s"])
        events = sorted(
            [(rng.uniform(0.3, window), "worker") for _ in range(worker_kills)]
            + [(rng.uniform(0.3, window), "api") for _ in range(api_kills)]
        )
        downs = [rng.uniform(*api_down_s) for _ in range(api_kills)]
        report["window_s"] = round(window, 1)
        store = get_engine(f"sqlite:///{data / 'swabsim.db'}")
        injected = collections.Counter()
        skipped = 0
        api_lock = threading.Lock()
        restarter: threading.Thread | None = None
        errors: list[BaseException] = []

        def restart(down: float) -> None:
            nonlocal api, url
            time.sleep(down)
            try:
                new_api, new_url = start_api(logs, data, scheduler=addr, token=token, port=port, env=env)
            except BaseException as exc:  # reported after the fault phase
                errors.append(exc)
                return
            with api_lock:
                api, url = new_api, new_url

        for t_ev, ev in events:
            time.sleep(max(0.0, t0 + t_ev - time.perf_counter()))
            if _store_terminal(store, ids):
                skipped += 1  # nothing left to disturb
                continue
            if ev == "worker":
                try:
                    pids = worker_pids(addr)
                except Exception as exc:  # every worker restarting at this moment
                    log(f"  no worker to kill ({type(exc).__name__})")
                    skipped += 1
                    continue
                if not pids:
                    skipped += 1
                    continue
                victim = rng.choice(sorted(pids))
                try:
                    os.kill(pids[victim], signal.SIGKILL)
                except ProcessLookupError:
                    skipped += 1
                    continue
                injected["worker"] += 1
                log(
                    f"  t={time.perf_counter() - t0:5.1f} s  SIGKILL worker process {pids[victim]} ({victim})"
                )
            else:
                if restarter is not None:
                    restarter.join()  # the previous restart must be up before the next kill
                with api_lock:
                    api.kill(signal.SIGKILL)
                injected["api"] += 1
                down = downs[injected["api"] - 1]
                log(f"  t={time.perf_counter() - t0:5.1f} s  SIGKILL API; restart in {down:.1f} s")
                restarter = threading.Thread(target=restart, args=(down,))
                restarter.start()
        if restarter is not None:
            restarter.join()
        if errors:
            raise errors[0]
        report["faults"] = {
            "worker_kills": injected["worker"],
            "api_kills": injected["api"],
            "skipped_nothing_left_running": skipped,
            "jobs_claimed_again": None,
            "last_fault_s": round(time.perf_counter() - t0, 1),
        }
        st = _wait_terminal(lambda: url, ids, timeout)
        report["disturbed_s"] = round(time.perf_counter() - t0, 1)

        # 3. checks
        with httpx.Client(base_url=url, timeout=60) as c:
            listing = c.get("/api/v1/jobs", params={"limit": 500}).json()
            report["jobs_in_store"] = listing["total"]
            report["expected_in_store"] = 2 * n_jobs
            states = collections.Counter(st[i]["state"] for i in ids)
            report["states"] = dict(states)
            report["attempts"] = {
                str(k): v for k, v in sorted(collections.Counter(st[i]["attempts"] for i in ids).items())
            }
            report["faults"]["jobs_claimed_again"] = sum(1 for i in ids if st[i]["attempts"] > 1)
            report["failed_errors"] = sorted({st[i]["error"] for i in ids if st[i]["state"] == "failed"})[:5]

            commits = collections.Counter()
            for w in workers:
                for line in w.log().splitlines():
                    if '"job succeeded"' in line and "{" in line:
                        try:
                            commits[json.loads(line[line.index("{") :]).get("job_id")] += 1
                        except ValueError:
                            pass
            report["duplicates"] = sum(1 for i in ids + ref_ids if commits[i] > 1)
            report["commits_logged"] = sum(commits[i] for i in ids)
            results_root = data / "results"
            folders_wrong = []
            mismatches = {}
            compared = 0
            for i, (kind, _body), ref in zip(ids, jobs, reference):
                if st[i]["state"] != "succeeded":
                    continue
                run_dirs = (
                    sorted(p.name for p in (results_root / i).iterdir())
                    if (results_root / i).is_dir()
                    else []
                )
                if len(run_dirs) != 1:
                    folders_wrong.append((i, run_dirs))
                if ref is None:  # failed undisturbed too: nothing to compare with
                    continue
                compared += 1
                problems = diff_results(ref, fetch_result(c, st[i]))
                if problems:
                    mismatches[i] = [kind, problems]
            report["result_folders_not_one"] = len(folders_wrong)
            report["results_compared"] = compared
            report["results_equal"] = compared - len(mismatches)
            report["mismatches"] = dict(list(mismatches.items())[:5])
            report["lost"] = len(ids) - len(st)
    finally:
        if api is not None:
            api.kill()
        for p in reversed(procs):
            p.kill()
    return report


def ok(rep: dict) -> bool:
    """The acceptance rule: nothing lost, nothing duplicated, every job terminal and every succeeded
    result equal to the undisturbed one."""
    return (
        rep["lost"] == 0
        and rep["duplicates"] == 0
        and rep["jobs_in_store"] == rep["expected_in_store"]
        and sum(rep["states"].values()) == rep["jobs"]
        and rep["results_equal"] == rep["results_compared"]
        and rep["result_folders_not_one"] == 0
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--worker-kills", type=int, default=8)
    ap.add_argument("--api-kills", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--window",
        type=float,
        default=None,
        help="s over which the faults are spread (default: 80%% of the undisturbed run)",
    )
    ap.add_argument("--allowed-failures", type=int, default=20, help="distributed.scheduler.allowed-failures")
    ap.add_argument("--workdir", default=None, help="data folder and logs (default: a temporary folder)")
    args = ap.parse_args(argv)
    workdir = make_workdir(args.workdir, "swabsim-faults-")
    rep = run(
        workdir,
        n_jobs=args.jobs,
        seed=args.seed,
        worker_kills=args.worker_kills,
        api_kills=args.api_kills,
        n_workers=args.workers,
        window_s=args.window,
        allowed_failures=args.allowed_failures,
        log=log_stderr,
    )
    return print_report(rep, workdir, ok)


if __name__ == "__main__":
    sys.exit(main())
