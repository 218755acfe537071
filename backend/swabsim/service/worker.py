"""What runs on a Dask worker: :func:`execute_job` claims a job in the job store, runs it with
:func:`swabsim.studies.runner.run_job`, and writes progress, the outcome and the result files
itself. The API process only submits this function; it never runs physics.

A monitor thread beside the job flushes progress to the store (at most every 0.25 s), writes a
heartbeat, and polls the store for a cancel request or a loss of ownership (every 0.25 s): the job's
``cancelled()`` callback only reads a flag, so the physics can ask it every step for free.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
import uuid
from pathlib import Path

from distributed import get_worker, worker_client

from ..settings import get_settings
from ..studies import kinds
from ..studies.runner import JobCancelled, run_job
from . import crud
from .core.logging import JsonFormatter, RedactFilter, job_context
from .db import get_engine
from .importer import run_import
from .models import MAX_MESSAGES, JobState
from .results import discard_run, jsonable, prune_runs, write_results

__all__ = ["SERVICE_KINDS", "JobSuperseded", "execute_job"]

log = logging.getLogger(__name__)

#: kinds the service runs itself (besides those of the job-kind table, swabsim.studies.kinds)
SERVICE_KINDS = ("import",)
POLL_S = 0.25
HEARTBEAT_S = 2.0
#: the job's thread asks the store itself when the monitor has not for this long (see ``cancelled``)
STARVED_S = 1.0


class JobSuperseded(Exception):
    """This run lost ownership of its job (another run claimed it, or it was finished elsewhere)."""


class _Monitor(threading.Thread):
    def __init__(self, engine, job_id: str, run_id: str, messages: list):
        super().__init__(name=f"swabsim-monitor-{job_id[:8]}", daemon=True)
        self.engine, self.job_id, self.run_id = engine, job_id, run_id
        self.messages = list(messages or [])[-MAX_MESSAGES:]
        self._lock = threading.Lock()
        self._progress = 0.0
        self._message = "running"
        self._dirty = True
        self._halt = threading.Event()
        self.cancel_flag = threading.Event()
        self.lost = threading.Event()
        self._last_beat = 0.0
        self._last_check = time.monotonic()

    # --- callbacks handed to the job (called from the job's thread) ---
    def progress(self, fraction: float, message: str = "") -> None:
        try:
            f = min(1.0, max(0.0, float(fraction)))
        except (TypeError, ValueError):
            return
        with self._lock:
            self._progress = f
            if message and message != self._message:
                self._message = str(message)[:500]
                self.messages.append({"t": time.time(), "p": f, "m": self._message})
                del self.messages[:-MAX_MESSAGES]
            self._dirty = True

    def cancelled(self) -> bool:
        """Whether the job must stop. Reads the monitor's flags; only when the monitor has not read the
        store for ``STARVED_S`` (the compiled engine holds the GIL between its segments, so under load
        the monitor thread can wait seconds for it) does the job's thread read the store itself."""
        if not self._flagged() and time.monotonic() - self._last_check > STARVED_S:
            try:
                self._check()
            except Exception as exc:  # the store briefly unreachable: the monitor keeps trying
                log.warning("job store unreachable from the job: %s", exc)
                self._last_check = time.monotonic()
        return self._flagged()

    def _flagged(self) -> bool:
        return self.cancel_flag.is_set() or self.lost.is_set()

    # --- the thread ---
    def snapshot(self) -> tuple[float, str, list]:
        with self._lock:
            self._dirty = False
            return self._progress, self._message, list(self.messages)

    def flush(self) -> None:
        with self._lock:
            dirty = self._dirty
        now = time.monotonic()
        if not dirty and now - self._last_beat < HEARTBEAT_S:
            return
        p, m, msgs = self.snapshot()
        owned = crud.heartbeat(
            self.engine,
            self.job_id,
            self.run_id,
            progress=p if dirty else None,
            message=m if dirty else None,
            messages=msgs if dirty else None,
        )
        self._last_beat = now
        if not owned:
            self._check()

    def _check(self) -> None:
        self._last_check = time.monotonic()
        state, run_id, cancel = crud.read_control(self.engine, self.job_id)
        if cancel:
            self.cancel_flag.set()
        if state != JobState.running.value or run_id != self.run_id:
            self.lost.set()

    def run(self) -> None:
        while not self._halt.wait(POLL_S):
            try:
                self._check()
                self.flush()
            except Exception as exc:  # the store may be briefly unreachable: keep the job going
                log.warning("job store unreachable from the monitor: %s", exc)

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=5.0)


_logging_ready = False


def _ensure_logging() -> None:
    """Once per worker process: swabsim's records as JSON lines (with the job id) on stderr."""
    global _logging_ready
    if _logging_ready:
        return
    _logging_ready = True
    try:
        get_worker()
    except Exception:  # called directly (tests, scripts): leave the host's logging alone
        return
    s = get_settings()
    lg = logging.getLogger("swabsim")
    if not any(h.get_name() == "swabsim-worker" for h in lg.handlers):
        h = logging.StreamHandler()
        h.set_name("swabsim-worker")
        h.setFormatter(
            JsonFormatter() if s.log_json else logging.Formatter("%(levelname)s %(name)s: %(message)s")
        )
        secrets = [s.api_token] if s.api_token else []
        secrets += [e.partition(":")[2].strip() for e in (s.api_tokens or "").split(",") if ":" in e]
        h.addFilter(RedactFilter([x for x in secrets if x]))
        lg.addHandler(h)
        lg.propagate = False
    lg.setLevel(s.log_level.upper())


def _worker_name() -> str:
    try:
        return get_worker().address
    except Exception:
        return f"{socket.gethostname()}:pid{os.getpid()}"


def _run(kind: str, params: dict, monitor: _Monitor, data_dir: Path):
    if kind == "import":
        return run_import(params, data_dir=data_dir, progress=monitor.progress, cancelled=monitor.cancelled)
    if kinds.get(kind).fan_out:  # chunks fan out on the cluster: the task secedes from the worker's pool
        try:
            with worker_client(separate_thread=True) as client:  # secede: chunks may use this slot
                return run_job(
                    kind, params, progress=monitor.progress, cancelled=monitor.cancelled, client=client
                )
        except ValueError as exc:  # not inside a Dask task (a direct call): run in-process
            if "No worker found" not in str(exc) and "not running" not in str(exc):
                raise
    return run_job(kind, params, progress=monitor.progress, cancelled=monitor.cancelled, client=None)


def execute_job(job_id: str, database_url: str, results_dir: str) -> str:
    """Run job ``job_id`` to a terminal state (or to the point where another run owns it).

    Returns what happened: ``succeeded``, ``failed``, ``cancelled``, ``superseded`` or ``skipped``
    (already terminal / cancelled before start). Infrastructure errors (the job store unreachable
    at the end) propagate, so that Dask's retries apply."""
    _ensure_logging()
    engine = get_engine(database_url)
    run_id = uuid.uuid4().hex
    with job_context(job_id):
        row = crud.claim_job(engine, job_id, run_id, _worker_name())
        if row is None:
            log.info("job not claimable (terminal or cancelled); skipping")
            return "skipped"
        log.info("job claimed", extra={"kind": row["kind"], "attempt": row["attempts"], "run_id": run_id})
        monitor = _Monitor(engine, job_id, run_id, row["messages"])
        monitor.start()
        t0 = time.perf_counter()
        try:
            output = _run(row["kind"], row["params"], monitor, Path(results_dir).parent)
            if monitor.lost.is_set():
                raise JobSuperseded()
        except (JobCancelled, JobSuperseded) as exc:
            monitor.stop()
            if monitor.lost.is_set() or isinstance(exc, JobSuperseded):
                log.info("run superseded; stopping")
                return "superseded"
            _, _, msgs = monitor.snapshot()
            crud.finish_job(
                engine, job_id, run_id, JobState.cancelled.value, messages=msgs, message="cancelled"
            )
            log.info("job cancelled")
            return "cancelled"
        except Exception as exc:
            monitor.stop()
            if monitor.lost.is_set():
                return "superseded"
            if monitor.cancel_flag.is_set():
                crud.finish_job(engine, job_id, run_id, JobState.cancelled.value, message="cancelled")
                return "cancelled"
            tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
            log.exception("job failed: %s", tb)
            _, _, msgs = monitor.snapshot()
            crud.finish_job(engine, job_id, run_id, JobState.failed.value, error=tb, messages=msgs)
            return "failed"
        monitor.stop()
        summary = jsonable(output.summary)
        manifest = write_results(Path(results_dir), job_id, run_id, output)
        _, _, msgs = monitor.snapshot()
        msgs = (msgs + [{"t": time.time(), "p": 1.0, "m": "succeeded"}])[-MAX_MESSAGES:]
        if crud.finish_job(
            engine,
            job_id,
            run_id,
            JobState.succeeded.value,
            summary=summary,
            artifacts=manifest,
            messages=msgs,
            progress=1.0,
        ):
            prune_runs(Path(results_dir), job_id, keep=run_id)
            log.info("job succeeded", extra={"run_s": round(time.perf_counter() - t0, 3)})
            return "succeeded"
        discard_run(Path(results_dir), job_id, run_id)
        log.info("result not committed: the job was finished or claimed by another run")
        return "superseded"
