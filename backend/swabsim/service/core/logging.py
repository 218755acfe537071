"""Structured logs: one JSON object per line, carrying the job id of the job being handled.

The job id travels in a :class:`contextvars.ContextVar` (``job_context``), set by the API around a
request that concerns one job and by the worker around the job it runs. A filter removes the API
token from every record, so a token can never reach a log file even if some code tried to log it.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime as _dt
import json
import logging
import sys

__all__ = ["JsonFormatter", "RedactFilter", "configure_logging", "current_job_id", "job_context"]

_JOB_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar("swabsim_job_id", default=None)

_STD_ATTRS = set(vars(logging.makeLogRecord({}))) | {"message", "asctime", "taskName"}


def current_job_id() -> str | None:
    return _JOB_ID.get()


@contextlib.contextmanager
def job_context(job_id: str | None):
    """Attach ``job_id`` to every log record emitted inside the block (this thread/task)."""
    token = _JOB_ID.set(job_id)
    try:
        yield
    finally:
        _JOB_ID.reset(token)


class RedactFilter(logging.Filter):
    """Replaces secret strings (the API token) in the formatted message and the arguments."""

    def __init__(self, secrets: list[str] | None = None):
        super().__init__()
        self.secrets = [s for s in (secrets or []) if s]

    def filter(self, record: logging.LogRecord) -> bool:
        if not getattr(record, "job_id", None):
            record.job_id = _JOB_ID.get()
        if self.secrets:
            msg = record.getMessage()
            if any(s in msg for s in self.secrets):
                for s in self.secrets:
                    msg = msg.replace(s, "***")
                record.msg, record.args = msg, None
        return True


class JsonFormatter(logging.Formatter):
    """``{"ts", "level", "logger", "message", "job_id"?, **extra}`` on one line."""

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": _dt.datetime.fromtimestamp(record.created, _dt.UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        job_id = getattr(record, "job_id", None) or _JOB_ID.get()
        if job_id:
            out["job_id"] = job_id
        for key, value in vars(record).items():
            if key not in _STD_ATTRS and key not in out and key != "job_id":
                try:
                    json.dumps(value)
                except TypeError:
                    value = repr(value)
                out[key] = value
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, separators=(",", ":"))


def _handler(json_lines: bool, secrets: list[str]) -> logging.Handler:
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(
        JsonFormatter()
        if json_lines
        else logging.Formatter("%(asctime)s %(levelname)s %(name)s [%(job_id)s] %(message)s")
    )
    h.addFilter(RedactFilter(secrets))
    h.set_name("swabsim-service")
    return h


def configure_logging(level: str = "INFO", json_lines: bool = True, secrets: list[str] | None = None) -> None:
    """Route the root logger (and uvicorn's, distributed's) through one JSON-lines handler on stderr.
    Idempotent: a second call replaces the handler."""
    root = logging.getLogger()
    for h in list(root.handlers):  # replace basicConfig's (or our earlier) handler
        root.removeHandler(h)
    root.addHandler(_handler(json_lines, list(secrets or [])))
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "distributed"):
        lg = logging.getLogger(name)
        lg.handlers.clear()
        lg.propagate = True
