#!/usr/bin/env python3
"""API fuzzing with schemathesis against the app's own OpenAPI schema: every operation, positive
and negative generation, on the in-process ASGI app (default) or a live server (``--url``).

The app under test has a bearer token configured (sent with every generated request), no reachable
Dask scheduler (so nothing queued ever runs), and a store seeded with a succeeded ``simulate`` and
a succeeded ``sweep`` (run in-process), so that besides random ids (404) the result routes are also
fuzzed on real results, and the anatomy routes on real anatomies.

Checks on every response: no status >= 500 (``/ready``'s documented 503 without workers excepted),
the status code is documented, the content type and headers are the documented ones, and the body
conforms to the response schema. Prints one JSON document (requests per operation, failures).

    .venv/bin/python scripts/fuzz_api.py                   # 60 examples per operation and mode
    .venv/bin/python scripts/fuzz_api.py --examples 300 --seed 2
    .venv/bin/python scripts/fuzz_api.py --live --duration 600   # the live stack, 10 minutes

``--live`` starts ``swabsim serve --workers 2`` (a real Dask LocalCluster, free ports, a temporary
data folder, a token, bounded queues) and runs the schemathesis command line against it over HTTP:
every phase (examples, coverage, fuzzing, stateful), a request timeout, for ``--duration`` seconds.
Every schemathesis *error* (a timeout, a dropped connection) counts, not only check failures. A
sampler beside it reads ``/health`` (latency) and the number of unfinished jobs (``/metrics``)
every 0.5 s, so the report says whether the API stayed responsive and the queue within its limit.

The bounded version in the suite is ``tests/reliability/test_api_fuzz.py``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import secrets
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["CHECK_NAMES", "fuzz", "make_app"]

#: the response checks (schemathesis's names); request-side checks (positive data accepted /
#: negative data rejected) are left out: the job models' cross-field rules (an ``end`` or both
#: angles, lines on the ellipses) and the open reads cannot be expressed in OpenAPI
CHECK_NAMES = (
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_headers_conformance",
    "response_schema_conformance",
)


def make_app(workdir: Path, token: str):
    """The app on a fresh store in ``workdir``, with ``token``, no reachable scheduler, and two
    succeeded jobs; returns ``(app, {"simulate": id, "sweep": id})``."""
    from swabsim.service import crud, db
    from swabsim.service.core.config import load_config
    from swabsim.service.main import create_app
    from swabsim.service.worker import execute_job
    from swabsim.settings import Settings
    from swabsim.studies import kinds

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from reliability_harness import BENT_TUBE_END

    data = Path(workdir) / "data"
    cfg = load_config(
        Settings(data_dir=data),
        database_url=f"sqlite:///{data / 'swabsim.db'}",
        dask_scheduler=None,
        api_token=token,
    )
    db.migrate(cfg.database_url)
    engine = db.get_engine(cfg.database_url)
    seeded = {}
    for kind, body in (
        (
            "simulate",
            {
                "anatomy": "bent_tube",
                "start": [0, 0, 0],
                "end": BENT_TUBE_END,
                "force": 0.05,
                "time_limit": 0.1,
            },
        ),
        (
            "sweep",
            {"anatomy": "bent_tube", "samples": 6, "time_limit": 0.1, "bins": 2, "nodes": 11, "seed": 1},
        ),
    ):
        params = kinds.get(kind).params.model_validate(body).model_dump(mode="json")
        row = crud.create_job(engine, kind, params)
        assert execute_job(row["id"], cfg.database_url, str(cfg.results_dir)) == "succeeded"
        seeded[kind] = row["id"]
    # a scheduler address nothing listens on: jobs are stored and stay queued
    return create_app(cfg, scheduler="tcp://127.0.0.1:9"), seeded


def _checks():
    import schemathesis.checks as core
    from schemathesis.checks import load_all_checks
    from schemathesis.specs.openapi import checks as oc

    load_all_checks()
    out = []
    for name in CHECK_NAMES:
        out.append(getattr(core, name, None) or getattr(oc, name))
    return out


def fuzz(
    app=None,
    url: str | None = None,
    token: str | None = None,
    seeded: dict | None = None,
    examples: int = 60,
    fixed_examples: int | None = None,
    seed: int = 0,
    log=print,
) -> dict:
    """Run every operation ``examples`` times per generation mode (positive, negative), plus
    ``fixed_examples`` (default ``examples // 2``) positive examples on the seeded jobs and the
    analytic anatomies. Returns ``{"requests", "per_operation", "failures", "status_counts", ...}``."""
    import hypothesis
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from schemathesis import GenerationMode

    if app is not None:
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    else:
        schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    checks = _checks()
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    fixed_examples = examples // 2 if fixed_examples is None else fixed_examples
    seeded = seeded or {}
    ops = [r.ok() for r in schema.get_all_operations()]
    per_op: dict[str, int] = collections.Counter()
    status_counts: dict[str, int] = collections.Counter()
    failures: list[dict] = []
    seen_failures: set[str] = set()
    slowest: dict[str, float] = {}

    def variants(op):
        """(label, mode, fixed path parameters, example count)"""
        yield "positive", GenerationMode.POSITIVE, None, examples
        yield "negative", GenerationMode.NEGATIVE, None, examples
        if not fixed_examples:
            return
        names = {p.name for p in op.path_parameters}
        if "job_id" in names:
            for kind, jid in seeded.items():
                fixed = {"job_id": jid}
                if "name" in names:
                    fixed["name"] = "trace.json" if op.path.endswith("/files/{name}") else "success_rate"
                yield f"positive job={kind}", GenerationMode.POSITIVE, fixed, fixed_examples
        elif "name" in names and op.path.startswith("/api/v1/anatomies/"):
            for anatomy in ("bent_tube", "halfspace", "narrow_tube"):
                yield (
                    f"positive anatomy={anatomy}",
                    GenerationMode.POSITIVE,
                    {"name": anatomy},
                    fixed_examples,
                )

    t0 = time.perf_counter()
    for op in ops:
        label_op = f"{op.method.upper()} {op.path}"
        for label, mode, fixed, n in variants(op):
            count = [0]

            @hypothesis.seed(seed)
            @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
            @given(case=op.as_strategy(generation_mode=mode, path_parameters=fixed))
            def run_case(case):
                count[0] += 1
                t_req = time.perf_counter()
                try:
                    response = case.call(headers=headers, timeout=60)  # a hang fails the run
                except Exception as exc:  # the transport itself failed (an app exception in-process)
                    key = f"{label_op} transport {type(exc).__name__}"
                    if key not in seen_failures:
                        seen_failures.add(key)
                        failures.append(
                            {"operation": label_op, "variant": label, "failure": repr(exc)[:1500]}
                        )
                    return
                dt = time.perf_counter() - t_req
                slowest[label_op] = max(slowest.get(label_op, 0.0), dt)
                if op.path == "/ready" and response.status_code == 503:
                    status_counts["503 /ready"] += 1
                    return  # documented: no worker is connected
                status_counts[str(response.status_code)] += 1
                try:
                    case.validate_response(response, checks=checks, headers=headers)
                except BaseException as exc:  # schemathesis raises a FailureGroup (BaseExceptionGroup)
                    if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                        raise
                    text = str(exc)
                    key = f"{label_op} {text.splitlines()[2] if len(text.splitlines()) > 2 else text[:80]}"
                    if key not in seen_failures:
                        seen_failures.add(key)
                        failures.append({"operation": label_op, "variant": label, "failure": text[:2500]})

            t1 = time.perf_counter()
            run_case()
            per_op[f"{label_op} [{label}]"] = count[0]
            log(f"{label_op:55s} {label:28s} {count[0]:4d} requests {time.perf_counter() - t1:6.2f} s")
    return {
        "operations": len(ops),
        "requests": sum(per_op.values()),
        "seconds": round(time.perf_counter() - t0, 1),
        "per_operation": dict(per_op),
        "status_counts": dict(sorted(status_counts.items())),
        "server_errors": sum(v for k, v in status_counts.items() if k.startswith("5") and k != "503 /ready"),
        "failures": failures,
        "slowest_ms": {k: round(1000 * v, 1) for k, v in sorted(slowest.items(), key=lambda kv: -kv[1])[:5]},
        "checks": list(CHECK_NAMES),
        "seed": seed,
    }


LIVE_CHECKS = CHECK_NAMES


def _unfinished(metrics_text: str) -> int:
    """Queued + running jobs from ``/metrics`` (``swabsim_jobs{kind,state}``)."""
    n = 0.0
    for line in metrics_text.splitlines():
        if line.startswith("swabsim_jobs{") and ('state="queued"' in line or 'state="running"' in line):
            n += float(line.rsplit(" ", 1)[1])
    return int(n)


class _Sampler:
    """Every ``period`` s: ``/health``'s latency and the unfinished jobs (a thread, stops itself)."""

    def __init__(self, url: str, period: float = 0.5, limit_s: float = 300.0):
        import threading

        self.url, self.period, self.limit_s = url, period, limit_s
        self.health_s: list[float] = []
        self.slow: list[tuple[str, float]] = []  # (UTC time, seconds) of /health answers over 0.5 s
        self.health_errors: list[str] = []
        self.unfinished: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        import httpx

        t_end = time.monotonic() + self.limit_s
        with httpx.Client(timeout=5.0) as c:
            while not self._stop.wait(self.period) and time.monotonic() < t_end:
                t = time.perf_counter()
                try:
                    r = c.get(self.url + "/health")
                    dt = time.perf_counter() - t
                    self.health_s.append(dt)
                    if dt > 0.5:
                        self.slow.append((time.strftime("%H:%M:%S", time.gmtime()), round(dt, 3)))
                    if r.status_code != 200:
                        self.health_errors.append(f"status {r.status_code}")
                except Exception as exc:
                    self.health_errors.append(f"{type(exc).__name__}: {exc}"[:200])
                try:
                    self.unfinished.append(_unfinished(c.get(self.url + "/metrics").text))
                except Exception:
                    pass

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(10)


def _summarise_ndjson(path: Path) -> dict:
    """Counts of schemathesis's events: test cases, failures (by check) and errors (by kind)."""
    failures: collections.Counter = collections.Counter()
    errors: list[dict] = []
    cases = 0
    statuses: collections.Counter = collections.Counter()
    phases: set[str] = set()
    if not path.exists():
        return {"cases": 0, "failures": {}, "errors": [{"error": f"no report at {path}"}]}
    for line in path.read_text(errors="replace").splitlines():
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        ((name, body),) = ev.items() if isinstance(ev, dict) and len(ev) == 1 else ((None, ev),)
        if not isinstance(body, dict):
            continue
        phase = body.get("phase")
        if isinstance(phase, dict) and phase.get("name"):
            phases.add(str(phase["name"]))
        if name == "ScenarioFinished":
            recorder = body.get("recorder") or {}
            for case_id, case in (recorder.get("cases") or {}).items():
                cases += 1
            for interactions in (recorder.get("interactions") or {}).values():
                resp = (interactions or {}).get("response") or {}
                if "status_code" in resp:
                    statuses[str(resp["status_code"])] += 1
            for checks in (recorder.get("checks") or {}).values():
                for chk in checks or []:
                    if chk.get("status") in ("failure", "FAILURE"):
                        failures[chk.get("name", "?")] += 1
        elif name == "NonFatalError":
            info = body.get("info") or {}
            errors.append(
                {
                    "label": body.get("label"),
                    "kind": info.get("title") or body.get("value", {}).get("type"),
                    "message": str(info.get("message") or body.get("value"))[:300],
                }
            )
    return {
        "cases": cases,
        "status_counts": dict(sorted(statuses.items())),
        "failures": dict(failures),
        "errors": errors,
        "phases": sorted(phases),
    }


def _slow_requests(log_text: str) -> list[dict]:
    """The server's own "slow or failed request" records (over 1 s, or 5xx), slowest first."""
    out = []
    for line in log_text.splitlines():
        if "slow or failed request" not in line:
            continue
        try:
            d = json.loads(line[line.index("{") :])
        except ValueError:
            continue
        out.append({k: d.get(k) for k in ("ts", "method", "path", "status", "seconds")})
    return sorted(out, key=lambda d: -(d["seconds"] or 0))[:30]


def live(
    duration: float = 120.0,
    workers: int = 2,
    examples: int = 20,
    seed: int = 0,
    request_timeout: float = 10.0,
    max_queued_per_token: int = 40,
    max_queued: int = 60,
    workdir: Path | None = None,
    log=print,
) -> dict:
    """``swabsim serve --workers N`` on a free port and the schemathesis CLI against it (see the
    module docstring). Returns the report; ``ok`` is 0 server errors, 0 failures, 0 errors, the
    queue within its limit and every /health under 1 s."""
    import subprocess

    from reliability_harness import make_workdir, prepare_workdir, start_api

    workdir = make_workdir(str(workdir) if workdir else None, "swabsim-live-fuzz-")
    data, logs, env = prepare_workdir(workdir)
    token = secrets.token_urlsafe(32)
    env.update(
        SWABSIM_MAX_QUEUED_PER_TOKEN=str(max_queued_per_token),
        SWABSIM_MAX_QUEUED=str(max_queued),
        SWABSIM_LOG_LEVEL="WARNING",
    )
    t0 = time.perf_counter()
    proc, url = start_api(logs, data, workers=workers, token=token, env=env, ready_timeout=300)
    startup_s = time.perf_counter() - t0
    log(f"swabsim serve --workers {workers} ready at {url} in {startup_s:.1f} s")
    ndjson = workdir / "schemathesis.ndjson"
    argv = [
        str(Path(sys.executable).parent / "schemathesis"),
        "run",
        f"{url}/openapi.json",
        "--phases",
        "examples,coverage,fuzzing,stateful",
        "--checks",
        ",".join(LIVE_CHECKS),
        "--request-timeout",
        str(request_timeout),
        "--max-time",
        str(int(duration)),
        "--max-examples",
        str(examples),
        "--seed",
        str(seed),
        "--workers",
        "1",
        "--header",
        f"Authorization: Bearer {token}",
        "--report",
        "ndjson",
        "--report-ndjson-path",
        str(ndjson),
        "--no-color",
        "--suppress-health-check",
        "all",
        "--generation-database",
        "none",
    ]
    out_path = workdir / "schemathesis.out"
    rc = None
    try:
        with _Sampler(url, limit_s=duration + 600) as sampler, open(out_path, "wb") as out:
            t1 = time.perf_counter()
            try:
                rc = subprocess.run(
                    argv,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    timeout=duration + 300,
                    env=os.environ.copy(),
                    cwd=workdir,
                ).returncode
            except subprocess.TimeoutExpired:
                rc = "timeout"
            fuzz_s = time.perf_counter() - t1
    finally:
        server_rc = proc.stop()
    text = out_path.read_text(errors="replace")
    summary = _summarise_ndjson(ndjson)
    server_log = proc.log()
    health = sorted(sampler.health_s)
    rep = {
        "url": url,
        "workers": workers,
        "duration_s": round(fuzz_s, 1),
        "startup_s": round(startup_s, 1),
        "schemathesis_exit": rc,
        "schemathesis_tail": text[-3000:],
        **summary,
        "server_errors": sum(v for k, v in summary.get("status_counts", {}).items() if k.startswith("5")),
        "health_samples": len(health),
        "health_max_s": round(health[-1], 4) if health else None,
        "health_p99_s": round(health[int(0.99 * (len(health) - 1))], 4) if health else None,
        "health_errors": sampler.health_errors[:10],
        "health_over_0_5_s": sampler.slow[:50],
        "server_slow_requests": _slow_requests(server_log),
        "max_unfinished": max(sampler.unfinished, default=0),
        "max_queued": max_queued,
        "max_queued_per_token": max_queued_per_token,
        "server_exit": server_rc,
        "server_tracebacks": server_log.count("Traceback"),
        "seed": seed,
        "request_timeout_s": request_timeout,
    }
    rep["ok"] = bool(
        rep["server_errors"] == 0
        and not rep["failures"]
        and not rep["errors"]
        and rep["max_unfinished"] <= max_queued
        and not rep["health_errors"]
        and (rep["health_max_s"] or 0) < 1.0
        and rep["cases"] > 0
    )
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=60, help="per operation and generation mode")
    ap.add_argument("--fixed-examples", type=int, default=None, help="per seeded job / anatomy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--url", default=None, help="a live server instead of the in-process app")
    ap.add_argument("--token", default=None, help="its SWABSIM_API_TOKEN (with --url)")
    ap.add_argument("--live", action="store_true", help="start `swabsim serve` and fuzz it over HTTP")
    ap.add_argument("--duration", type=float, default=120.0, help="--live: schemathesis --max-time, s")
    ap.add_argument("--workers", type=int, default=2, help="--live: worker processes")
    ap.add_argument("--request-timeout", type=float, default=10.0, help="--live: per request, s")
    ap.add_argument("--max-queued-per-token", type=int, default=40, help="--live: the server's limit")
    ap.add_argument("--max-queued", type=int, default=60, help="--live: the server's limit")
    args = ap.parse_args(argv)
    logf = lambda m: print(m, file=sys.stderr, flush=True)
    if args.live:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        rep = live(
            duration=args.duration,
            workers=args.workers,
            examples=args.examples,
            seed=args.seed,
            request_timeout=args.request_timeout,
            max_queued_per_token=args.max_queued_per_token,
            max_queued=args.max_queued,
            log=logf,
        )
        print(json.dumps(rep, indent=1))
        return 0 if rep["ok"] else 1
    if args.url:
        rep = fuzz(
            url=args.url, token=args.token, examples=args.examples, fixed_examples=0, seed=args.seed, log=logf
        )
    else:
        workdir = Path(tempfile.mkdtemp(prefix="swabsim-fuzz-"))
        os.environ.setdefault("SWABSIM_DATA_DIR", str(workdir / "data"))
        token = secrets.token_urlsafe(32)
        app, seeded = make_app(workdir, token)
        rep = fuzz(
            app,
            token=token,
            seeded=seeded,
            examples=args.examples,
            fixed_examples=args.fixed_examples,
            seed=args.seed,
            log=logf,
        )
    print(json.dumps(rep, indent=1))
    return 0 if not rep["failures"] and rep["server_errors"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
