"""Every read and write of the job store. The API and the workers both call these; each write is one
conditional UPDATE (compare-and-set on ``state`` and ``run_id``), so concurrent writers never
overwrite each other and a superseded run can no longer change a job.

Ownership: a run *claims* a job by writing a fresh ``run_id``; from then on only that run may write
progress or the outcome. A resubmission (API restart, worker crash) claims again with a new id and so
supersedes the old run, which notices (its writes match no row) and stops.
"""

from __future__ import annotations

import time
import uuid
from typing import Any

from sqlalchemy import JSON, Engine, String, and_, case, func, insert, literal, select, update

from .models import ACTIVE_STATES, MAX_MESSAGES, TERMINAL_STATES, JobState, jobs

__all__ = [
    "active_jobs",
    "cancel_if_active",
    "claim_job",
    "count_unfinished",
    "counts_by_state",
    "create_job",
    "create_job_bounded",
    "durations",
    "fail_job",
    "finish_job",
    "get_job",
    "heartbeat",
    "list_jobs",
    "new_job_id",
    "read_control",
    "request_cancel",
]


def new_job_id() -> str:
    return uuid.uuid4().hex


def _row(r) -> dict[str, Any] | None:
    return None if r is None else dict(r._mapping)


def _active(cancel_requested: bool | None = None) -> tuple:
    """The job is queued or running (and, unless None, its ``cancel_requested`` is as given)."""
    if cancel_requested is None:
        return (jobs.c.state.in_(ACTIVE_STATES),)
    return jobs.c.state.in_(ACTIVE_STATES), jobs.c.cancel_requested.is_(cancel_requested)


def _owned_by(run_id: str) -> tuple:
    """The job is running under ``run_id`` (no later claim has superseded this run)."""
    return jobs.c.run_id == run_id, jobs.c.state == JobState.running.value


def _ended(state: str, now: float, message: str | None = None, **values: Any) -> dict[str, Any]:
    """The values that make a job terminal in ``state`` at ``now`` (message: the state by default)."""
    return dict(
        state=state,
        finished_at=now,
        updated_at=now,
        revision=jobs.c.revision + 1,
        message=message or state,
        **values,
    )


def _update_if(conn, job_id: str, where: tuple, values: dict[str, Any]) -> bool:
    """The one conditional write: ``UPDATE jobs SET values WHERE id = job_id AND where...``.
    True when it changed the job, False when the condition no longer held (nothing written)."""
    return conn.execute(update(jobs).where(jobs.c.id == job_id, *where).values(**values)).rowcount == 1


def _cancel_if_requested(conn, job_id: str, now: float) -> bool:
    return _update_if(conn, job_id, _active(cancel_requested=True), _ended(JobState.cancelled.value, now))


def _new_values(kind: str, params: dict, job_id: str | None, owner: str | None, cost: dict | None) -> dict:
    now = time.time()
    return dict(
        id=job_id or new_job_id(),
        kind=kind,
        state=JobState.queued.value,
        params=params,
        progress=0.0,
        message="queued",
        messages=[{"t": now, "p": 0.0, "m": "queued"}],
        created_at=now,
        updated_at=now,
        attempts=0,
        cancel_requested=False,
        revision=1,
        owner=owner,
        cost=cost,
    )


def _full_row(values: dict) -> dict:
    return values | {
        "error": None,
        "started_at": None,
        "finished_at": None,
        "heartbeat_at": None,
        "run_id": None,
        "worker": None,
        "summary": None,
        "artifacts": None,
    }


def create_job(
    engine: Engine,
    kind: str,
    params: dict,
    job_id: str | None = None,
    *,
    owner: str | None = None,
    cost: dict | None = None,
) -> dict:
    values = _new_values(kind, params, job_id, owner, cost)
    with engine.begin() as conn:
        conn.execute(insert(jobs).values(**values))
    return _full_row(values)


def _unfinished(owner: str | None = None, by_owner: bool = False):
    cond = [jobs.c.state.in_(ACTIVE_STATES)]
    if by_owner:
        cond.append(jobs.c.owner.is_(None) if owner is None else jobs.c.owner == owner)
    return select(func.count()).select_from(jobs).where(*cond).scalar_subquery()


def count_unfinished(engine: Engine, owner: str | None = None, by_owner: bool = False) -> int:
    """Queued and running jobs (of ``owner`` when ``by_owner``)."""
    with engine.connect() as conn:
        return int(conn.execute(select(_unfinished(owner, by_owner))).scalar_one())


def create_job_bounded(
    engine: Engine,
    kind: str,
    params: dict,
    *,
    owner: str | None,
    cost: dict | None,
    max_per_owner: int,
    max_total: int,
) -> tuple[dict | None, tuple[str, int] | None]:
    """Insert a queued job only while ``owner`` has fewer than ``max_per_owner`` and the store fewer
    than ``max_total`` unfinished (queued or running) jobs: one ``INSERT ... SELECT ... WHERE``, so
    the count and the insert are one statement (a limit <= 0 is no limit). Returns (row, None), or
    (None, (scope, count)) with scope ``owner`` or ``total`` when refused (nothing written)."""
    values = _new_values(kind, params, None, owner, cost)
    cols = list(values)
    types = {"params": JSON, "messages": JSON, "cost": JSON, "owner": String}
    sel = select(*[literal(values[c], types.get(c)).label(c) for c in cols])
    cond = []
    if max_per_owner > 0:
        cond.append(_unfinished(owner, True) < max_per_owner)
    if max_total > 0:
        cond.append(_unfinished() < max_total)
    if cond:
        sel = sel.where(and_(*cond))
    with engine.begin() as conn:
        # RETURNING, not rowcount: psycopg reports -1 for INSERT ... SELECT
        inserted = conn.execute(insert(jobs).from_select(cols, sel).returning(jobs.c.id)).first()
        if inserted is not None:
            return _full_row(values), None
        mine = int(conn.execute(select(_unfinished(owner, True))).scalar_one())
        if max_per_owner > 0 and mine >= max_per_owner:
            return None, ("owner", mine)
        return None, ("total", int(conn.execute(select(_unfinished())).scalar_one()))


def get_job(engine: Engine, job_id: str) -> dict | None:
    with engine.connect() as conn:
        return _row(conn.execute(select(jobs).where(jobs.c.id == job_id)).first())


def list_jobs(
    engine: Engine,
    *,
    state: str | None = None,
    kind: str | None = None,
    limit: int = 50,
    offset: int = 0,
    owner: str | None = None,
) -> tuple[list[dict], int]:
    """Newest first; ``owner``: only that token's jobs."""
    cond = []
    if owner is not None:
        cond.append(jobs.c.owner == owner)
    if state:
        cond.append(jobs.c.state == state)
    if kind:
        cond.append(jobs.c.kind == kind)
    with engine.connect() as conn:
        total = conn.execute(select(func.count()).select_from(jobs).where(*cond)).scalar_one()
        rows = conn.execute(
            select(jobs)
            .where(*cond)
            .order_by(jobs.c.created_at.desc(), jobs.c.id)
            .limit(limit)
            .offset(offset)
        ).all()
    return [_row(r) for r in rows], int(total)


def claim_job(engine: Engine, job_id: str, run_id: str, worker: str) -> dict | None:
    """Take ownership of a queued or running job for a new run. None if the job is terminal, unknown
    or cancel was requested (then it is marked cancelled here)."""
    now = time.time()
    with engine.begin() as conn:
        claimed = _update_if(
            conn,
            job_id,
            _active(cancel_requested=False),
            dict(
                state=JobState.running.value,
                run_id=run_id,
                worker=worker,
                started_at=now,
                heartbeat_at=now,
                updated_at=now,
                attempts=jobs.c.attempts + 1,
                revision=jobs.c.revision + 1,
                progress=0.0,
                message="running",
                error=None,
            ),
        )
        if not claimed:
            _cancel_if_requested(conn, job_id, now)
            return None
        return _row(conn.execute(select(jobs).where(jobs.c.id == job_id)).first())


def heartbeat(
    engine: Engine,
    job_id: str,
    run_id: str,
    *,
    progress: float | None = None,
    message: str | None = None,
    messages: list | None = None,
) -> bool:
    """Record liveness (and progress) of the owning run. False: this run no longer owns the job."""
    now = time.time()
    values: dict[str, Any] = {"heartbeat_at": now}
    if progress is not None:
        values.update(progress=float(progress), updated_at=now, revision=jobs.c.revision + 1)
    if message is not None:
        values["message"] = message
    if messages is not None:
        values["messages"] = messages[-MAX_MESSAGES:]
    with engine.begin() as conn:
        return _update_if(conn, job_id, _owned_by(run_id), values)


def read_control(engine: Engine, job_id: str) -> tuple[str | None, str | None, bool]:
    """(state, run_id, cancel_requested) of a job; (None, None, False) if it vanished."""
    with engine.connect() as conn:
        r = conn.execute(
            select(jobs.c.state, jobs.c.run_id, jobs.c.cancel_requested).where(jobs.c.id == job_id)
        ).first()
    return (None, None, False) if r is None else (r.state, r.run_id, bool(r.cancel_requested))


def finish_job(
    engine: Engine,
    job_id: str,
    run_id: str,
    state: str,
    *,
    summary: dict | None = None,
    artifacts: dict | None = None,
    error: str | None = None,
    message: str | None = None,
    messages: list | None = None,
    progress: float | None = None,
) -> bool:
    """The owning run writes the outcome. Idempotent: False (and nothing written) when the job is no
    longer running under ``run_id`` (already finished, cancelled or superseded)."""
    assert state in TERMINAL_STATES
    now = time.time()
    values = _ended(state, now, message, heartbeat_at=now)
    if summary is not None:
        values["summary"] = summary
    if artifacts is not None:
        values["artifacts"] = artifacts
    if error is not None:
        values["error"] = error
    if messages is not None:
        values["messages"] = messages[-MAX_MESSAGES:]
    if progress is not None:
        values["progress"] = progress
    with engine.begin() as conn:
        return _update_if(conn, job_id, _owned_by(run_id), values)


def request_cancel(engine: Engine, job_id: str) -> dict | None:
    """Flag a job for cancellation; a queued one becomes cancelled at once, a running one when its
    worker notices (within a second). Terminal jobs are left as they are. None if unknown."""
    now = time.time()
    queued = jobs.c.state == JobState.queued.value
    row = get_job(engine, job_id)  # a read first: an unknown or finished job takes no write lock
    if row is None or row["state"] in TERMINAL_STATES or row["cancel_requested"]:
        return row
    with engine.begin() as conn:
        _update_if(
            conn,
            job_id,
            _active(cancel_requested=False),
            dict(
                cancel_requested=True,
                updated_at=now,
                revision=jobs.c.revision + 1,
                state=case((queued, JobState.cancelled.value), else_=jobs.c.state),
                finished_at=case((queued, now), else_=jobs.c.finished_at),
                message=case((queued, "cancelled"), else_="cancel requested"),
            ),
        )
        return _row(conn.execute(select(jobs).where(jobs.c.id == job_id)).first())


def fail_job(engine: Engine, job_id: str, reason: str) -> bool:
    """Mark an active job failed (from the API: the worker pool gave up on it)."""
    now = time.time()
    with engine.begin() as conn:
        return _update_if(conn, job_id, _active(), _ended(JobState.failed.value, now, error=reason))


def cancel_if_active(engine: Engine, job_id: str) -> bool:
    """Mark an active, cancel-requested job cancelled (its worker is gone)."""
    with engine.begin() as conn:
        return _cancel_if_requested(conn, job_id, time.time())


def active_jobs(engine: Engine) -> list[dict]:
    """Queued and running jobs, oldest first (id, state, kind, owner, created_at, cancel_requested,
    heartbeat_at)."""
    with engine.connect() as conn:
        rows = conn.execute(
            select(
                jobs.c.id,
                jobs.c.state,
                jobs.c.kind,
                jobs.c.owner,
                jobs.c.created_at,
                jobs.c.cancel_requested,
                jobs.c.heartbeat_at,
            )
            .where(jobs.c.state.in_(ACTIVE_STATES))
            .order_by(jobs.c.created_at)
        ).all()
    return [_row(r) for r in rows]


def counts_by_state(engine: Engine) -> list[tuple[str, str, int]]:
    with engine.connect() as conn:
        rows = conn.execute(
            select(jobs.c.kind, jobs.c.state, func.count()).group_by(jobs.c.kind, jobs.c.state)
        )
        return [(k, s, int(n)) for k, s, n in rows]


def durations(engine: Engine) -> list[tuple[str, str, float]]:
    """(kind, state, run seconds) of finished jobs that ran."""
    with engine.connect() as conn:
        rows = conn.execute(
            select(jobs.c.kind, jobs.c.state, jobs.c.finished_at - jobs.c.started_at).where(
                jobs.c.state.in_(TERMINAL_STATES),
                jobs.c.started_at.is_not(None),
                jobs.c.finished_at.is_not(None),
            )
        )
        return [(k, s, float(d)) for k, s, d in rows]
