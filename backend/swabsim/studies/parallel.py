"""Run many insertions: in-process, or fanned out over a Dask cluster in chunks.

Work is shipped as ``(EngineOptions, starts, ends, forces)``: a worker builds the anatomy, collision
field and engine itself (cached per process, :func:`setup`), so no field is ever pickled. A chunk is
one :func:`swabsim.physics.simulate_batch` call (insertions in lockstep: the per-step overhead is paid
once per chunk, not once per insertion). Results come back in the order of the inputs whatever the chunking or the number of
workers, so a seeded study gives the same numbers in-process and on a cluster (to the last few bits of
floating point: batched BLAS products may round differently).

Clients: ``client=None`` runs in-process. A ``distributed.Client`` runs the chunks on its workers.
A job that runs as a task on a Dask worker (a service job) is given the client of
``distributed.worker_client()``, so that it secedes from the worker's thread pool while it waits.
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from .kinds import JobCancelled
from .output import anatomy_hash
from .params import EngineOptions
from .simulate_job import controller_params, simulation_setup

__all__ = [
    "LINE_KEYS",
    "anatomy_sha256",
    "check_same_anatomy",
    "dask_client",
    "engine_options",
    "evaluate_lines",
    "map_tasks",
    "n_workers",
    "run_lines",
    "setup",
]

#: per-insertion arrays returned by :func:`evaluate_lines` / :func:`run_lines` (shape (B,))
LINE_KEYS = (
    "reached",
    "time_to_reach_s",
    "mean_strain_energy_J",
    "max_strain_energy_J",
    "objective",
    "max_contact_force_N",
    "mean_contact_force_N",
    "contact_count",
    "contact_steps",
    "steps",
    "diverged",
    "max_compression_mm",
    "escaped",
    "max_grasp_force_N",
    "aborted",
    "arrival_detected_s",
    "dt_s",
    "start_overlap_mm",
    "stopped_stalled_s",
)

DEFAULT_CHUNK = 128


def engine_options(p) -> EngineOptions:
    """The engine-option part of any job's parameters (hashable, picklable)."""
    return EngineOptions.model_validate(p.model_dump(include=set(EngineOptions.model_fields)))


@functools.lru_cache(maxsize=8)
def setup(opts: EngineOptions):
    """(anatomy, field, target, swab, contact) for these engine options, built once per process."""
    return simulation_setup(opts)


@functools.lru_cache(maxsize=8)
def anatomy_sha256(opts: EngineOptions) -> str:
    """The hash of the anatomy this process simulates for ``opts`` (see :func:`output.anatomy_hash`)."""
    return anatomy_hash(setup(opts)[0])[0]


def check_same_anatomy(opts: EngineOptions, hashes) -> None:
    """Raise if any worker simulated a different version of the anatomy than this process has."""
    mine = anatomy_sha256(opts)
    other = sorted({str(h) for h in hashes} - {mine})
    if other:
        raise RuntimeError(
            f"anatomy: {opts.anatomy!r} changed while the study ran (this process has "
            f"{mine[:12]}, a worker simulated {other[0][:12]}); run it again"
        )


def evaluate_lines(
    opts: EngineOptions,
    starts,
    ends,
    forces,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
) -> dict[str, np.ndarray]:
    """One batch of insertions: starts, ends (B, 3) m, forces (B,) N -> arrays (B,) of :data:`LINE_KEYS`
    plus ``final_tip`` (B, 3), ``wall_time_s`` (scalar array) and ``anatomy_sha256`` (str). Runs where it
    is called."""
    from ..physics import simulate_batch

    _, field, target, swab, contact = setup(opts)
    starts = np.asarray(starts, float).reshape(-1, 3)
    ends = np.asarray(ends, float).reshape(-1, 3)
    forces = np.asarray(forces, float).reshape(-1)
    try:
        res = simulate_batch(
            starts,
            ends,
            forces,
            field=field,
            target=target,
            swab=swab,
            contact=contact,
            dt=opts.dt,
            max_step_travel=opts.max_step_travel,
            time_limit=opts.time_limit,
            stall_time=opts.stall_time,
            progress=progress,
            should_stop=should_stop,
            controller=controller_params(opts),
        )
    except InterruptedError:
        raise JobCancelled("cancelled") from None
    out = {k: np.asarray(getattr(res, k)) for k in LINE_KEYS}
    out["final_tip"] = np.asarray(res.final_tip)
    out["wall_time_s"] = np.asarray(res.wall_time_s)
    out["anatomy_sha256"] = anatomy_sha256(opts)
    return out


def _eval_chunk(opts: EngineOptions, starts, ends, forces, *, should_stop=None, emit=None, progress=None):
    # a map_tasks task (module-level so that Dask pickles it by reference)
    return evaluate_lines(opts, starts, ends, forces, should_stop=should_stop, progress=progress)


def n_workers(client) -> int:
    """Number of workers of a client (1 for in-process)."""
    if client is None:
        return 1
    try:
        return max(1, len(client.scheduler_info()["workers"]))
    except Exception:
        return 1


@contextlib.contextmanager
def dask_client(client) -> Iterator[Any]:
    """The client to submit on (None: in-process). A job that itself runs as a task on a Dask worker
    is handed the client of ``distributed.worker_client()`` (the service's worker does this, and the
    task secedes from the worker's pool while it waits); it is used as given."""
    yield client


def map_tasks(
    fn: Callable,
    items: Sequence[tuple],
    *,
    client=None,
    weights: Sequence[float] | None = None,
    progress: Callable[[float], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
    on_message: Callable[[Any], None] | None = None,
) -> list:
    """``[fn(*item, should_stop=..., emit=..., progress=...) for item in items]``, in input order.

    In-process (``client=None``): tasks run one after the other; ``should_stop`` is ``cancelled``,
    ``emit`` is ``on_message`` and ``progress`` reports the fraction of the running task.
    On a client: tasks run on its workers; ``should_stop`` reads a Dask ``Event`` that is set when
    ``cancelled()`` turns true (checked every 0.2 s, pending tasks are cancelled too), ``emit`` puts
    msgpack-able messages on a Dask ``Queue`` that is drained into ``on_message`` while waiting, and
    ``progress`` is None. Either way :class:`JobCancelled` is raised on cancellation and
    ``progress(fraction)`` is called as tasks finish, weighted by ``weights``."""
    cancelled = cancelled or (lambda: False)
    w = np.asarray(weights if weights is not None else [1.0] * len(items), float)
    total = float(w.sum()) or 1.0
    results: list = [None] * len(items)
    if not items:
        return results
    with dask_client(client) as c:
        if c is not None:
            return _map_dask(c, fn, items, w, total, progress, cancelled, on_message)
    done = 0.0
    for i, item in enumerate(items):
        if cancelled():
            raise JobCancelled("cancelled")

        def sub(f, _i=i, _d=done):
            if progress is not None:
                progress((_d + w[_i] * min(max(float(f), 0.0), 1.0)) / total)

        results[i] = fn(*item, should_stop=cancelled, emit=on_message, progress=sub)
        done += w[i]
        if progress is not None:
            progress(done / total)
    return results


class _RemoteStop:
    """should_stop() on a worker: is the job's Dask Event set? (checked at most every 0.5 s)"""

    def __init__(self, name: str):
        self.name = name
        self._event = None
        self._last = 0.0
        self._set = False

    def __call__(self) -> bool:
        now = time.monotonic()
        if not self._set and now - self._last > 0.5:
            from distributed import Event

            if self._event is None:
                self._event = Event(self.name)
            self._set = bool(self._event.is_set())
            self._last = now
        return self._set


def _remote(fn, stop_name: str, queue_name: str | None, *item):
    """Runs on a worker: ``fn`` with the Dask-backed stop flag and message queue."""
    emit = None
    if queue_name is not None:
        from distributed import Queue

        q = Queue(queue_name)

        def emit(msg):
            q.put(msg)

    return fn(*item, should_stop=_RemoteStop(stop_name), emit=emit, progress=None)


def _map_dask(c, fn, items, w, total, progress, cancelled, on_message) -> list:
    from distributed import Event, Queue, wait

    tag = uuid.uuid4().hex
    stop_name = f"swabsim-stop-{tag}"
    stop = Event(stop_name, client=c)
    queue = Queue(f"swabsim-msg-{tag}", client=c) if on_message is not None else None
    qname = queue.name if queue is not None else None
    futures = [c.submit(_remote, fn, stop_name, qname, *item, pure=False) for item in items]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list = [None] * len(items)
    pending = set(futures)
    done = 0.0

    def drain():
        if queue is None:
            return
        while True:
            msgs = queue.get(batch=True)
            if not msgs:
                return
            for m in msgs:
                on_message(m)

    try:
        while pending:
            if cancelled():
                stop.set()
                raise JobCancelled("cancelled")
            try:
                finished, pending = wait(pending, timeout=0.2, return_when="FIRST_COMPLETED")
            except TimeoutError:
                finished = set()
            drain()
            for f in finished:
                i = index[f.key]
                results[i] = f.result()  # re-raises a task's exception here
                done += w[i]
            if progress is not None and finished:
                progress(done / total)
        drain()
    except BaseException:
        stop.set()
        c.cancel(list(pending))
        raise
    finally:
        if queue is not None:
            with contextlib.suppress(Exception):
                queue.close()
    return results


def run_lines(
    opts: EngineOptions,
    starts,
    ends,
    forces,
    *,
    client=None,
    chunk: int = DEFAULT_CHUNK,
    progress: Callable[[float], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> dict[str, np.ndarray]:
    """Many insertions in chunks of ``chunk`` (in-process or on the client's workers).

    Insertions are grouped by force before chunking (slow, low-force ones run together, fast ones
    finish early together), and the results are put back in input order: arrays (n,) of
    :data:`LINE_KEYS`, ``final_tip`` (n, 3), and ``wall_time_s`` (total engine seconds, summed over
    chunks) and ``chunk_wall_time_s`` (per chunk)."""
    starts = np.asarray(starts, float).reshape(-1, 3)
    ends = np.asarray(ends, float).reshape(-1, 3)
    forces = np.asarray(forces, float).reshape(-1)
    n = len(starts)
    if ends.shape != (n, 3) or forces.shape != (n,):
        raise ValueError("start/end/force: shapes must be (n, 3), (n, 3), (n,)")
    if n == 0:
        raise ValueError("samples: nothing to simulate")
    order = np.argsort(forces, kind="stable")
    k = max(1, int(chunk))
    n_chunks = math.ceil(n / k)
    # balance chunk sizes (no tiny last chunk)
    bounds = np.linspace(0, n, n_chunks + 1).round().astype(int)
    idx = [order[bounds[i] : bounds[i + 1]] for i in range(n_chunks)]
    items = [(opts, starts[ix], ends[ix], forces[ix]) for ix in idx]

    t0 = time.perf_counter()
    parts = map_tasks(
        _eval_chunk,
        items,
        client=client,
        weights=[len(ix) for ix in idx],
        progress=progress,
        cancelled=cancelled,
    )
    check_same_anatomy(opts, [p["anatomy_sha256"] for p in parts])
    out: dict[str, np.ndarray] = {}
    for key in LINE_KEYS + ("final_tip",):
        first = parts[0][key]
        arr = np.zeros((n,) + first.shape[1:], dtype=first.dtype)
        for ix, part in zip(idx, parts):
            arr[ix] = part[key]
        out[key] = arr
    out["chunk_wall_time_s"] = np.array([float(p["wall_time_s"]) for p in parts])
    out["wall_time_s"] = np.asarray(float(out["chunk_wall_time_s"].sum()))
    out["elapsed_s"] = np.asarray(time.perf_counter() - t0)
    return out
