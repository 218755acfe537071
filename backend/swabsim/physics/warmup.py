"""Compile the engine's kernels ahead of use.

numba compiles each kernel on its first call and keeps the machine code in its on-disk cache (next
to the sources, or NUMBA_CACHE_DIR). A cold compile of the engine takes 10-20 s and holds the GIL;
in a service worker that is 10-20 s during which the job's monitor cannot notice a cancel request.
``swabsim warmup`` (run by the test script and by ``swabsim serve``) fills the cache
once, so every later process only loads it (well under a second)."""

from __future__ import annotations

import time

import numpy as np

__all__ = ["warmup"]


class _PythonOnly:
    """A field seen only through its Python query: exercises the per-step Python loop."""

    def __init__(self, field):
        self._field = field

    def query(self, points):
        return self._field.query(points)


class _TinyGrid:
    """A coarse distance grid of a field in the node-table form of the engine's compiled grid query
    (FIELD_GRID; anatomy.sdf.GridField offers the same spec), without importing the anatomy package."""

    def __init__(self, field, h: float = 0.002):
        ax = [np.arange(-0.006, 0.08, h), np.arange(-0.006, 0.0061, h), np.arange(-0.006, 0.02, h)]
        shape = tuple(len(a) for a in ax)
        pts = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
        d, n = field.query(pts)
        self.table = np.concatenate([d[:, None], n], axis=1).astype(np.float32)
        origin = np.array([a[0] for a in ax])
        self.par = np.concatenate(
            [origin / h, np.array(shape, float) - 1.0 - 1e-9, [1.0 / h, shape[1], shape[2], h]]
        )

    def kernel_spec(self):
        from ._kernels import FIELD_GRID

        return FIELD_GRID, self.par, self.table

    def query(self, points):
        from ._kernels import field_query

        p = np.ascontiguousarray(points, dtype=float)
        dist, normal = np.empty(len(p)), np.empty((len(p), 3))
        field_query(self.kernel_spec()[0], self.par, self.table, p, dist, normal)
        return dist, normal


def warmup() -> float:
    """Run tiny insertions through every compiled path (compiled loop with the bent tube and with a
    distance grid, the Python loop, both contact schemes, traces, batches); returns seconds."""
    from .contact import ContactParams
    from .simulate import simulate, simulate_batch
    from .verify import _bent_tube_case

    t0 = time.perf_counter()
    field, target, _ = _bent_tube_case()
    start, end = np.zeros(3), np.array([0.07, 0.0, 0.01])
    for f in (field, _PythonOnly(field)):
        for scheme in ("implicit", "explicit"):
            simulate(
                start, end, 0.1, field=f, target=target, time_limit=0.02, contact=ContactParams(scheme=scheme)
            )
        simulate_batch(
            np.stack([start] * 3),
            np.stack([end] * 3),
            np.full(3, 0.1),
            field=f,
            target=target,
            time_limit=0.02,
        )
    # the same loop on a distance grid (the kind mesh anatomies use): the kernel's own node table
    simulate(start, end, 0.1, field=_TinyGrid(field), target=target, time_limit=0.02)
    return time.perf_counter() - t0
