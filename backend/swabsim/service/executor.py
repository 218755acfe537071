"""The API's link to the Dask worker pool: submits :func:`~swabsim.service.worker.execute_job` for
each job, watches the futures, and reconciles the job store with what is in flight.

Durability: the job store, not the Dask scheduler, is the source of truth. On start and then every
few seconds, every queued or running job that this process is not tracking is submitted again (after
an API restart, or a lost scheduler connection); the worker's claim supersedes any earlier run. A
worker that dies mid-job makes the scheduler run the task again elsewhere (``distributed.scheduler.
allowed-failures`` times); when it gives up (``KilledWorker``) the job is marked failed with that
reason. Cancel cancels the future and raises the job's cancel flag, which the worker polls.

Fair shares: a submit only wakes the dispatcher thread; the dispatcher (not the request) talks to
Dask. Interactive kinds (:data:`~swabsim.service.admission.INTERACTIVE_KINDS`) are sent at once, with
a Dask priority above every study's tasks (and lower for a token that already has many in flight, so
tokens interleave). Studies are admitted to the pool one per free *study slot* (one per worker;
with two or more workers the first is kept for interactive jobs and studies' own tasks run on the
others), the slot going to the token with the fewest studies in flight (then the oldest job). A
queued study therefore waits in the store, not on the pool: "running" means a worker is executing
it, and a simulate queued behind a hundred optimisations starts at once.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid

from distributed import Client, LocalCluster

from . import crud
from .admission import is_interactive
from .core.config import ServiceConfig
from .core.logging import job_context
from .db import get_engine
from .worker import execute_job

__all__ = ["Executor"]

log = logging.getLogger(__name__)

RECONCILE_S = 5.0
STALE_CANCEL_S = 10.0  # a cancel-requested running job whose heartbeat is this old is marked cancelled
TASK_RETRIES = 2  # re-runs of a task that raised (infrastructure errors: job errors are caught)
INTERACTIVE_PRIORITY = 100  # Dask priority of an interactive job (a study's tasks have 0)
STUDY_PRIORITY = 10  # a study's own task, so that a free slot starts it before other studies' parts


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
        self._inflight: dict[str, tuple[str, str | None]] = {}  # job id -> (kind, owner)
        self._wake = threading.Event()
        self.dispatches = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None
        self._workers_cache: tuple[float, list[str]] = (0.0, [])

    # --- lifecycle ---
    def start(self) -> None:
        """Connect in the background (a scheduler that is not up yet is retried) and reconcile."""
        self._thread = threading.Thread(target=self._loop, name="swabsim-executor", daemon=True)
        self._thread.start()

    def _connect(self) -> None:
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
                self.dispatch()
            except Exception as exc:  # scheduler or store not reachable yet: retry
                if self._stop.is_set():
                    break
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.warning("executor: %s (retrying)", self.last_error)
                if self.client is not None and self.client.status not in ("running", "connecting"):
                    self._drop_client()
            self._wake.wait(RECONCILE_S)
            self._wake.clear()

    def _drop_client(self) -> None:
        with self._lock:
            self._futures.clear()
            self._inflight.clear()
        try:
            self.client.close(timeout=2)
        except Exception:
            pass
        self.client = None

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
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
        """A job was stored as queued: wake the dispatcher, which sends it to the pool when its turn
        comes (at once for an interactive kind). Never blocks on Dask. False if there is no
        scheduler connection yet (the job is sent once there is)."""
        self._wake.set()
        return self.client is not None

    def study_slots(self) -> int:
        """Studies admitted to the pool at once: one per worker, less the worker kept for
        interactive jobs when there are two or more (at least one)."""
        n = self.n_workers() or self._n_workers or 1
        return max(1, n - 1 if n >= 2 else n)

    def _placement(self, kind: str) -> dict:
        """With two or more workers the first (by address) is kept for interactive jobs: they are
        placed there and studies' own tasks on the others (loosely: if those workers are gone the
        scheduler places the task elsewhere). A study's parts go to any worker."""
        addrs = self.worker_addresses()
        if len(addrs) < 2:
            return {}
        chosen = addrs[:1] if is_interactive(kind) else addrs[1:]
        return {"workers": chosen, "allow_other_workers": True}

    def _send(self, job_id: str, kind: str, owner: str | None, priority: int) -> bool:
        client = self.client
        if client is None:
            return False
        placement = self._placement(kind)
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
                    priority=priority,
                    **placement,
                )
            except Exception as exc:  # scheduler connection down: the dispatcher retries
                log.warning("could not submit the job (%s); it stays queued", exc)
                return False
            self._futures[job_id] = fut
            self._inflight[job_id] = (kind, owner)
            self.dispatches += 1
        fut.add_done_callback(lambda f, j=job_id: self._done(j, f))
        return True

    def cancel(self, job_id: str) -> None:
        with self._lock:
            fut = self._futures.pop(job_id, None)
            self._inflight.pop(job_id, None)
        self._wake.set()  # its study slot (if any) is free
        if fut is not None:
            try:
                fut.cancel()
            except Exception as exc:
                log.warning("could not cancel the future of %s: %s", job_id, exc)

    def _done(self, job_id: str, fut) -> None:
        with self._lock:
            if self._futures.get(job_id) is fut:
                del self._futures[job_id]
                self._inflight.pop(job_id, None)
        self._wake.set()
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

    def inflight(self) -> dict[str, tuple[str, str | None]]:
        """Jobs on the pool: id -> (kind, owner)."""
        with self._lock:
            return dict(self._inflight)

    def dispatch(self) -> int:
        """Bring the pool in line with the store; returns how many jobs were sent.

        Every active job not on the pool is considered: cancel-requested ones are settled; running
        ones (found after an API restart: they were admitted before) and interactive ones are sent
        at once; queued studies fill the free study slots, fairly across tokens."""
        if self.client is None:
            return 0
        now = time.time()
        inflight = self.inflight()
        studies_of: dict[str | None, int] = {}
        interactive_of: dict[str | None, int] = {}
        for kind, owner in inflight.values():
            bucket = interactive_of if is_interactive(kind) else studies_of
            bucket[owner] = bucket.get(owner, 0) + 1
        waiting: dict[str | None, list[dict]] = {}
        sent = 0
        for row in crud.active_jobs(self.engine):
            jid = row["id"]
            if jid in inflight:
                continue
            if row["cancel_requested"]:
                if row["state"] == "queued" or (now - (row["heartbeat_at"] or 0.0)) > STALE_CANCEL_S:
                    crud.cancel_if_active(self.engine, jid)
                continue
            kind, owner = row["kind"], row.get("owner")
            if is_interactive(kind):
                n = interactive_of.get(owner, 0)
                # a token's later interactive jobs go behind other tokens' first ones
                if self._send(jid, kind, owner, INTERACTIVE_PRIORITY - min(n, 50)):
                    interactive_of[owner] = n + 1
                    sent += 1
            elif row["state"] == "running":
                with job_context(jid):
                    log.info("resubmitting job found running in the store")
                if self._send(jid, kind, owner, STUDY_PRIORITY):
                    studies_of[owner] = studies_of.get(owner, 0) + 1
                    sent += 1
            else:
                waiting.setdefault(owner, []).append(row)  # oldest first (active_jobs' order)
        free = self.study_slots() - sum(studies_of.values())
        while free > 0 and waiting:
            owner = min(waiting, key=lambda o: (studies_of.get(o, 0), waiting[o][0]["created_at"]))
            row = waiting[owner].pop(0)
            if not waiting[owner]:
                del waiting[owner]
            if not self._send(row["id"], row["kind"], owner, STUDY_PRIORITY):
                break
            studies_of[owner] = studies_of.get(owner, 0) + 1
            free -= 1
            sent += 1
        return sent

    def reconcile(self) -> int:
        """Kept for callers of the earlier API: one dispatch pass."""
        return self.dispatch()

    # --- health ---
    def worker_addresses(self) -> list[str]:
        """Addresses of the workers known to the scheduler, sorted (cached for 1 s)."""
        t, addrs = self._workers_cache
        if time.monotonic() - t < 1.0:
            return addrs
        client = self.client
        addrs = []
        if client is not None:
            try:
                try:
                    info = client.scheduler_info(n_workers=-1)
                except TypeError:
                    info = client.scheduler_info()
                addrs = sorted(info["workers"])
            except Exception:
                addrs = []
        self._workers_cache = (time.monotonic(), addrs)
        return addrs

    def n_workers(self) -> int:
        """Workers known to the scheduler (cached for 1 s)."""
        return len(self.worker_addresses())
