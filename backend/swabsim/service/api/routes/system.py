"""``/health`` (liveness), ``/ready`` (database and workers) and ``/metrics`` (Prometheus)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from ... import db
from ..deps import StateDep
from ..errors import error_responses

router = APIRouter(tags=["system"])


@router.get("/health", summary="Liveness")
async def health() -> dict[str, str]:  # on the event loop: no thread-pool hop, answers while it is full
    return {"status": "ok"}


@router.get(
    "/ready",
    summary="Readiness: the database answers and at least one worker is up",
    responses=error_responses(503),
)
async def ready(state: StateDep) -> JSONResponse:
    out: dict = {"database": "ok", "workers": 0, "scheduler": None}
    ok = True
    try:
        await run_in_threadpool(db.check, state.config.database_url)
    except Exception as exc:
        out["database"] = f"error: {type(exc).__name__}"
        ok = False
    ex = state.executor
    out["workers"] = await run_in_threadpool(ex.n_workers)
    if ex.client is not None:
        out["scheduler"] = ex.client.scheduler.address if ex.client.scheduler else None
    if out["workers"] < 1:
        ok = False
        if ex.last_error:
            out["executor_error"] = ex.last_error
    out["status"] = "ready" if ok else "not ready"
    return JSONResponse(out, status_code=200 if ok else 503)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(state: StateDep) -> Response:
    t0 = time.perf_counter()
    data = generate_latest(state.metrics_registry)
    state.metrics_scrape_s = time.perf_counter() - t0
    return Response(data, media_type=CONTENT_TYPE_LATEST)
