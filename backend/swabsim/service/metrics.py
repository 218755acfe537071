"""Prometheus metrics, read from the job store at scrape time (so they cover every worker and
survive API restarts): jobs by kind and state, job run durations, simulation steps per second,
workers, and jobs in flight in this API process."""

from __future__ import annotations

from prometheus_client import CollectorRegistry
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily
from sqlalchemy import select

from . import crud
from .models import jobs

__all__ = ["DURATION_BUCKETS", "make_registry"]

DURATION_BUCKETS = (0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0, 1800.0, 7200.0)


class _StoreCollector:
    def __init__(self, engine, executor):
        self.engine, self.executor = engine, executor

    def collect(self):
        g = GaugeMetricFamily("swabsim_jobs", "Jobs in the store by kind and state", labels=["kind", "state"])
        for kind, state, n in crud.counts_by_state(self.engine):
            g.add_metric([kind, state], n)
        yield g

        by_kind: dict[str, list[float]] = {}
        for kind, _state, d in crud.durations(self.engine):
            by_kind.setdefault(kind, []).append(max(0.0, d))
        h = HistogramMetricFamily(
            "swabsim_job_duration_seconds", "Run time of finished jobs", labels=["kind"]
        )
        for kind, ds in sorted(by_kind.items()):
            buckets = [(str(b), sum(1 for d in ds if d <= b)) for b in DURATION_BUCKETS] + [("+Inf", len(ds))]
            h.add_metric([kind], buckets, sum(ds))
        yield h

        with self.engine.connect() as conn:
            rows = conn.execute(
                select(jobs.c.summary)
                .where(jobs.c.kind == "simulate", jobs.c.state == "succeeded")
                .order_by(jobs.c.finished_at.desc())
                .limit(100)
            ).all()
        rates = []
        for (s,) in rows:
            if s and s.get("steps") and s.get("wall_time_s"):
                rates.append(float(s["steps"]) / max(float(s["wall_time_s"]), 1e-9))
        sps = GaugeMetricFamily(
            "swabsim_simulation_steps_per_second",
            "Mean integrator steps per second of the last 100 simulate jobs",
        )
        sps.add_metric([], sum(rates) / len(rates) if rates else 0.0)
        yield sps

        w = GaugeMetricFamily("swabsim_workers", "Dask workers connected to the scheduler")
        w.add_metric([], self.executor.n_workers())
        yield w
        t = GaugeMetricFamily("swabsim_jobs_tracked", "Jobs this API process is tracking on the pool")
        t.add_metric([], len(self.executor.tracked()))
        yield t


def make_registry(engine, executor) -> CollectorRegistry:
    reg = CollectorRegistry(auto_describe=False)
    reg.register(_StoreCollector(engine, executor))
    return reg
