"""The job record: its SQL table (SQLAlchemy) and its public shapes (pydantic).

Times are UNIX seconds (float, UTC) in the table and ISO 8601 strings in the API. ``revision``
increases with every change of a job, so a poller or the event stream can tell what is new.
"""

from __future__ import annotations

import datetime as _dt
import time
from enum import Enum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import JSON, Boolean, Column, Float, Index, Integer, MetaData, String, Table, Text

__all__ = [
    "ACTIVE_STATES",
    "MAX_MESSAGES",
    "TERMINAL_STATES",
    "JobArtifacts",
    "JobBase",
    "JobCostPublic",
    "JobMessage",
    "JobPublic",
    "JobState",
    "JobsPublic",
    "jobs",
    "metadata",
]

MAX_MESSAGES = 50

metadata = MetaData()

jobs = Table(
    "jobs",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("kind", String(16), nullable=False),
    Column("state", String(16), nullable=False),
    Column("params", JSON, nullable=False),
    Column("progress", Float, nullable=False, default=0.0),
    Column("message", Text, nullable=True),
    Column("messages", JSON, nullable=False),
    Column("error", Text, nullable=True),
    Column("created_at", Float, nullable=False),
    Column("updated_at", Float, nullable=False),
    Column("started_at", Float, nullable=True),
    Column("finished_at", Float, nullable=True),
    Column("heartbeat_at", Float, nullable=True),
    Column("attempts", Integer, nullable=False, default=0),
    Column("run_id", String(32), nullable=True),
    Column("worker", String(255), nullable=True),
    Column("cancel_requested", Boolean, nullable=False, default=False),
    Column("revision", Integer, nullable=False, default=0),
    Column("summary", JSON, nullable=True),
    Column("artifacts", JSON, nullable=True),
    Column("owner", String(64), nullable=True),
    Column("cost", JSON, nullable=True),
    Index("ix_jobs_state_kind_created", "state", "kind", "created_at"),
    Index("ix_jobs_created", "created_at"),
    Index("ix_jobs_owner_state", "owner", "state"),
)


class JobState(str, Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


ACTIVE_STATES = (JobState.queued.value, JobState.running.value)
TERMINAL_STATES = (JobState.succeeded.value, JobState.failed.value, JobState.cancelled.value)


def _iso(t: float | None) -> str | None:
    return None if t is None else _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat()


class JobMessage(BaseModel):
    t: str = Field(description="When, ISO 8601 UTC.")
    progress: float = Field(description="Progress 0-1 at that moment.")
    text: str


class JobArtifacts(BaseModel):
    """Names of what a succeeded job stored besides its JSON summary."""

    arrays: list[str] = Field(default_factory=list, description="Array names inside /result/arrays (NPZ).")
    figures: list[str] = Field(default_factory=list, description="GET /result/figures/{name} (PNG).")
    files: list[str] = Field(default_factory=list, description="GET /result/files/{name}.")
    trace: bool = Field(False, description="Whether GET /result/trace has a playback trace.")


class JobCostPublic(BaseModel):
    """What the job will simulate: insertions x integrator steps (``ceil(time_limit / dt)``)."""

    insertions: int = Field(description="Insertions the job simulates (a study: all its parts).")
    steps: int = Field(description="Integrator steps per insertion at most.")
    insertion_steps: int = Field(description="insertions x steps; refused over SWABSIM_MAX_JOB_COST.")


class JobBase(BaseModel):
    kind: str = Field(description="A kind of GET /api/v1/kinds, or import (an anatomy upload).")
    params: dict[str, Any] = Field(description="The validated request body (the kind's parameter model).")


class JobPublic(JobBase):
    """One job as the API shows it."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"id": "3f0c...", "state": "running"}]})

    id: str
    state: JobState
    progress: float = Field(ge=0.0, le=1.0, description="Fraction done, 0-1.")
    message: str | None = Field(None, description="Latest progress message.")
    messages: list[JobMessage] = Field(description=f"The last {MAX_MESSAGES} progress messages.")
    error: str | None = Field(None, description="Why the job failed (state failed).")
    attempts: int = Field(description="Runs started: > 1 after a worker crash or an API restart.")
    cancel_requested: bool
    created_at: str
    started_at: str | None
    finished_at: str | None
    updated_at: str
    queued_s: float | None = Field(None, description="Seconds from creation to the (latest) start.")
    run_s: float | None = Field(None, description="Seconds from the (latest) start to the end, or so far.")
    revision: int = Field(description="Increases with every change of the record.")
    result: JobArtifacts | None = Field(None, description="Set once the job succeeded.")
    cost: JobCostPublic | None = Field(None, description="The job's size, estimated from its parameters.")
    owner: str | None = Field(None, description="Name of the token that submitted it (None: no token).")

    @classmethod
    def from_row(cls, row: dict, now: float | None = None) -> JobPublic:
        now = time.time() if now is None else now
        started, finished = row.get("started_at"), row.get("finished_at")
        art = row.get("artifacts")
        result = None
        if row["state"] == JobState.succeeded.value and art is not None:
            result = JobArtifacts(
                arrays=list((art.get("arrays") or {}).get("names", [])),
                figures=sorted(art.get("figures", {})),
                files=sorted(art.get("files", {})),
                trace=art.get("trace") is not None,
            )
        return cls(
            id=row["id"],
            kind=row["kind"],
            params=row["params"],
            state=row["state"],
            progress=min(1.0, max(0.0, float(row["progress"] or 0.0))),
            message=row.get("message"),
            messages=[
                JobMessage(t=_iso(m["t"]), progress=m.get("p", 0.0), text=m["m"])
                for m in row["messages"] or []
            ],
            error=row.get("error"),
            attempts=int(row.get("attempts") or 0),
            cancel_requested=bool(row.get("cancel_requested")),
            created_at=_iso(row["created_at"]),
            started_at=_iso(started),
            finished_at=_iso(finished),
            updated_at=_iso(row["updated_at"]),
            queued_s=None if started is None else round(started - row["created_at"], 6),
            run_s=None if started is None else round((finished or now) - started, 6),
            revision=int(row.get("revision") or 0),
            result=result,
            cost=row.get("cost"),
            owner=row.get("owner"),
        )


class JobsPublic(BaseModel):
    items: list[JobPublic]
    total: int = Field(description="Jobs matching the filters (all pages).")
    limit: int
    offset: int
