"""The API's link to the Dask worker pool: submits :func:`~swabsim.service.worker.execute_job` for
each job, watches the futures, and reconciles the job store with what is in flight.

Durability: the job store, not the Dask scheduler, is the source of truth. On start and then every
few seconds, every queued or running job that this process is not tracking is submitted again (after
an API restart, or a lost scheduler connection); the worker's claim supersedes any earlier run. A
worker that dies mid-job makes the scheduler run the task again elsewhere (``distributed.scheduler.
allowed-failures`` times); when it gives up (``KilledWorker``) the job is marked failed with that
reason. Cancel cancels the future and raises the job's cancel flag, which the worker polls.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid

from . import crud
from .core.config import ServiceConfig
from .core.logging import job_context
from .db import get_engine
from .worker import execute_job

__all__ = ["Executor"]

log = logging.getLogger(__name__)

RECONCILE_S = 5.0
STALE_CANCEL_S = 10.0  # a cancel-requested running job whose heartbeat is this old is marked cancelled
TASK_RETRIES = 2  # re-runs of a task that raised (infrastructure errors: job errors are caught)


class Executor:
    """Owns the ``distributed.Client`` (and the LocalCluster when no scheduler address is given).

    ``scheduler``: an address (``tcp://host:8786``), a ``distributed`` cluster object, or None for a
    LocalCluster of ``n_workers`` processes (default: the core count), one thread each."""

    def __init__(self, config: ServiceConfig, scheduler=None, n_workers: int | None = None):
        self.config = config
        self.engine = get_engine(config.database_url)
        self._scheduler = scheduler if scheduler is not None else config.dask_scheduler
        self._n_workers = n_workers or config.workers or os.cpu_count() or 1
        self.client = None
        self.cluster = None
        self._own_cluster = False
        self._futures: dict[str, object] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None
        self._workers_cache: tuple[float, int] = (0.0, 0)

    # --- lifecycle ---
    def start(self) -> None:
        """Connect in the background (a scheduler that is not up yet is retried) and reconcile."""
        self._thread = threading.Thread(target=self._loop, name="swabsim-executor", daemon=True)
        self._thread.start()

    def _connect(self) -> None:
        from distributed import Client, LocalCluster

        sched = self._scheduler
        if sched is None:
            self.cluster = LocalCluster(
                n_workers=self._n_workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                host="127.0.0.1",
            )
            self._own_cluster = True
            sched = self.cluster
        client = Client(sched, timeout="5s", set_as_default=False)
        self.client = client
        self.last_error = None
        log.info("connected to the Dask scheduler", extra={"scheduler": client.scheduler.address})

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self.client is None:
                    self._connect()
                self.reconcile()
            except Exception as exc:  # scheduler or store not reachable yet: retry
                if self._stop.is_set():
                    break
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.warning("executor: %s (retrying)", self.last_error)
                if self.client is not None and self.client.status not in ("running", "connecting"):
                    self._drop_client()
            self._stop.wait(RECONCILE_S)

    def _drop_client(self) -> None:
        with self._lock:
            self._futures.clear()
        try:
            self.client.close(timeout=2)
        except Exception:
            pass
        self.client = None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:  # a daemon: do not wait long for a connect that hangs
            self._thread.join(timeout=10 if self.client is not None else 1)
        if self.client is not None:
            try:
                self.client.close(timeout=5)
            except Exception:
                pass
        if self._own_cluster and self.cluster is not None:
            try:
                self.cluster.close(timeout=10)
            except Exception:
                pass
        self.client = None

    def wait_connected(self, timeout: float = 60.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.client is not None and self.n_workers() > 0:
                return True
            time.sleep(0.05)
        return False

    # --- jobs ---
    def submit(self, job_id: str) -> bool:
        """Send a job to the pool. False if there is no scheduler connection (the reconcile loop
        submits it once there is)."""
        client = self.client
        if client is None:
            return False
        with self._lock:
            if job_id in self._futures:
                return True
            try:
                fut = client.submit(
                    execute_job,
                    job_id,
                    self.config.database_url,
                    str(self.config.results_dir),
                    key=f"swabsim-job-{job_id}-{uuid.uuid4().hex[:8]}",
                    pure=False,
                    retries=TASK_RETRIES,
                )
            except Exception as exc:  # scheduler connection down: the reconcile loop retries
                log.warning("could not submit the job (%s); it stays queued", exc)
                return False
            self._futures[job_id] = fut
        fut.add_done_callback(lambda f, j=job_id: self._done(j, f))
        return True

    def cancel(self, job_id: str) -> None:
        with self._lock:
            fut = self._futures.pop(job_id, None)
        if fut is not None:
            try:
                fut.cancel()
            except Exception as exc:
                log.warning("could not cancel the future of %s: %s", job_id, exc)

    def _done(self, job_id: str, fut) -> None:
        with self._lock:
            if self._futures.get(job_id) is fut:
                del self._futures[job_id]
        if fut.status != "error":
            return
        with job_context(job_id):
            try:
                exc = fut.exception(timeout=5)
            except Exception as e:  # pragma: no cover - exception not retrievable
                exc = e
            name = type(exc).__name__
            if name == "KilledWorker":
                reason = (
                    "the worker process died while running this job, and Dask gave up after retrying "
                    f"it on another worker (KilledWorker): {exc}"
                )
            else:
                reason = f"the job's task failed outside the job code ({name}: {exc})"
            try:
                if crud.fail_job(self.engine, job_id, reason):
                    log.error("job failed: %s", reason)
            except Exception as e:
                log.error("could not record the failure of the job: %s", e)

    def tracked(self) -> set[str]:
        with self._lock:
            return set(self._futures)

    def reconcile(self) -> int:
        """Submit every active job this process is not tracking; returns how many were submitted."""
        if self.client is None:
            return 0
        n = 0
        now = time.time()
        tracked = self.tracked()
        for row in crud.active_jobs(self.engine):
            if row["id"] in tracked:
                continue
            if row["cancel_requested"]:
                if row["state"] == "queued" or (now - (row["heartbeat_at"] or 0.0)) > STALE_CANCEL_S:
                    crud.cancel_if_active(self.engine, row["id"])
                continue
            with job_context(row["id"]):
                log.info("resubmitting job found %s in the store", row["state"])
            if self.submit(row["id"]):
                n += 1
        return n

    # --- health ---
    def n_workers(self) -> int:
        """Workers known to the scheduler (cached for 1 s)."""
        t, n = self._workers_cache
        if time.monotonic() - t < 1.0:
            return n
        client = self.client
        if client is None:
            n = 0
        else:
            try:
                n = len(client.scheduler_info(n_workers=-1)["workers"])
            except TypeError:
                n = len(client.scheduler_info()["workers"])
            except Exception:
                n = 0
        self._workers_cache = (time.monotonic(), n)
        return n
