"""``/api/v1/jobs``: create a job of each kind, list, get, cancel, and the live event stream."""

# no `from __future__ import annotations`: the per-kind routes are built with runtime annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterable
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Path, Query, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel

from ....studies import kinds
from ... import crud
from ...admission import admit_and_create, owner_filter, visible
from ...core.logging import job_context
from ...models import TERMINAL_STATES, JobPublic, JobsPublic, JobState
from ...validation import validate_job
from ...worker import SERVICE_KINDS
from ..deps import EngineDep, StateDep
from ..errors import FieldError, error_responses

router = APIRouter(prefix="/jobs", tags=["jobs"])
log = logging.getLogger(__name__)

JobId = Annotated[str, Path(min_length=1, max_length=64, description="Job id (32 hex digits).")]
EVENT_POLL_S = 0.2
EVENT_MAX_S = 6 * 3600.0


def job_kinds() -> dict[str, type[BaseModel]]:
    """kind -> parameter model, from the job-kind table (:mod:`swabsim.studies.kinds`)."""
    return {name: k.params for name, k in kinds.load().items()}


#: the values of the ``kind`` filter: every kind of the table and the service's own (``import``)
KindFilter = Literal[(*kinds.names(), *SERVICE_KINDS)]


def _get_or_404(engine, job_id: str) -> dict:
    row = visible(crud.get_job(engine, job_id))
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no job {job_id!r}")
    return row


def _make_create(kind: str, model: type[BaseModel]):
    def create_job(params: Annotated[model, Body()], state: StateDep, response: Response) -> JobPublic:
        validate_job(kind, params)
        row = admit_and_create(state, kind, params)  # cost and queue limits (422 / 429), then stored
        with job_context(row["id"]):
            log.info("job queued", extra={"kind": kind})
            state.executor.submit(row["id"])
        response.headers["Location"] = f"/api/v1/jobs/{row['id']}"
        return JobPublic.from_row(row)

    create_job.__name__ = f"create_{kind}_job"
    create_job.__doc__ = (
        f"Queue a `{kind}` job. The body is the `{model.__name__}` model (SI units); answers 202 "
        "with the job record. Poll `GET /jobs/{id}` or stream `/jobs/{id}/events`."
    )
    return create_job


for _kind, _model in job_kinds().items():  # one route per kind of the table
    router.add_api_route(
        f"/{_kind}",
        _make_create(_kind, _model),
        methods=["POST"],
        status_code=status.HTTP_202_ACCEPTED,
        response_model=JobPublic,
        summary=f"Create a {_kind} job",
        name=f"create_{_kind}_job",
        responses=error_responses(401, 413, 429),
    )


@router.post("/{kind}", include_in_schema=False, status_code=422)
def unknown_kind(kind: str) -> None:
    raise FieldError(("path", "kind"), f"kind: unknown job kind {kind!r}; known: {', '.join(job_kinds())}")


@router.get("", summary="List jobs (newest first)")
def list_jobs(
    engine: EngineDep,
    state: Annotated[JobState | None, Query(description="Only jobs in this state.")] = None,
    kind: Annotated[
        KindFilter | None,
        Query(description="Only jobs of this kind."),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> JobsPublic:
    rows, total = crud.list_jobs(
        engine,
        state=state.value if state else None,
        kind=kind,
        limit=limit,
        offset=offset,
        owner=owner_filter(),
    )
    now = time.time()
    return JobsPublic(
        items=[JobPublic.from_row(r, now) for r in rows], total=total, limit=limit, offset=offset
    )


LONG_POLL_S = 0.01
MAX_WAIT_S = 30.0


@router.get(
    "/{job_id}", summary="One job: state, progress, messages, timings, error", responses=error_responses(404)
)
async def get_job(
    job_id: JobId,
    engine: EngineDep,
    revision: Annotated[
        int | None,
        Query(
            ge=0,
            le=2**62,
            description=(
                "Long poll: with wait_s, answer as soon as the job's revision differs from this one."
            ),
        ),
    ] = None,
    wait_s: Annotated[float, Query(ge=0.0, le=MAX_WAIT_S, description="Long-poll timeout, s.")] = 0.0,
) -> JobPublic:
    """The job record. With ``revision`` and ``wait_s`` it is a long poll: the answer comes when the
    record changes (or the job is terminal, or ``wait_s`` has passed), so a waiting client learns of
    progress and completion at once instead of polling."""
    row = await run_in_threadpool(_get_or_404, engine, job_id)
    if revision is not None and wait_s > 0:
        t_end = time.monotonic() + wait_s
        while (
            row["revision"] == revision and row["state"] not in TERMINAL_STATES and time.monotonic() < t_end
        ):
            await asyncio.sleep(LONG_POLL_S)
            row = await run_in_threadpool(_get_or_404, engine, job_id)
    return JobPublic.from_row(row)


@router.post(
    "/{job_id}/cancel",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Cancel a job",
    responses=error_responses(401, 404),
)
def cancel_job(job_id: JobId, state: StateDep) -> JobPublic:
    """A queued job is cancelled at once; a running one stops within about a second (its worker
    polls the flag). Cancelling a finished job changes nothing."""
    with job_context(job_id):
        row = visible(crud.get_job(state.engine, job_id)) and crud.request_cancel(state.engine, job_id)
        if row is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no job {job_id!r}")
        state.executor.cancel(job_id)  # the task stops either way; the worker records `cancelled`
    return JobPublic.from_row(row)


def _existing_job(job_id: JobId, engine: EngineDep) -> str:
    _get_or_404(engine, job_id)
    return job_id


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    responses=error_responses(404),
    summary="Live progress (server-sent events)",
)
async def job_events(
    job_id: Annotated[str, Depends(_existing_job)], engine: EngineDep
) -> AsyncIterable[ServerSentEvent]:
    """Server-sent events: ``job`` (the job record without params, whenever it changes; the event id is
    its revision) and a final ``end`` once the job is terminal."""
    last = None
    t_end = time.monotonic() + EVENT_MAX_S
    while time.monotonic() < t_end:
        row = await run_in_threadpool(crud.get_job, engine, job_id)
        if row is None:
            yield ServerSentEvent(event="end", data={"id": job_id, "state": None, "detail": "job deleted"})
            return
        if row["revision"] != last:
            last = row["revision"]
            pub = JobPublic.from_row(row).model_dump(mode="json", exclude={"params"})
            yield ServerSentEvent(event="job", id=str(last), data=pub)
        if row["state"] in TERMINAL_STATES:
            yield ServerSentEvent(event="end", data={"id": job_id, "state": row["state"]})
            return
        await asyncio.sleep(EVENT_POLL_S)
