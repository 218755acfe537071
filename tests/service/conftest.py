"""Fixtures of the service tests: one small Dask LocalCluster for the session (1 worker process),
a job store on SQLite and on the real PostgreSQL server (a database made for the test and dropped
after), and the app on that store."""

from __future__ import annotations

import os
import uuid

import pytest
from swabsim.service.core.config import load_config
from swabsim.settings import Settings

PG_ADMIN_URL = os.environ.get("SWABSIM_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/test")


def _warm_long_job() -> None:
    """The propagator of :func:`~.utils.factories.long_simulate_body` (101 nodes), computed here once
    per machine (then read from the cache), not inside a job that a test waits to cancel."""
    from swabsim.physics.integrator import propagator
    from swabsim.studies.params import SimulateParams
    from swabsim.studies.simulate_job import swab_params

    from .utils.factories import long_simulate_body

    p = SimulateParams.model_validate(long_simulate_body())
    propagator(swab_params(p), p.dt)


@pytest.fixture(scope="session")
def service_env(tmp_path_factory):
    """A data folder for the whole session, set before any worker process starts. The cache
    (propagators, tissue solids, SDF grids: content-addressed) stays where the settings put it, as in
    the anatomy tests: cold, the 101-node propagator of the long test job took 17-28 s to compute
    under load, longer than the tests give a job to be cancelled."""
    from swabsim.settings import get_settings

    cache = str(get_settings().resolved_cache_dir)
    keys = ("SWABSIM_DATA_DIR", "SWABSIM_CACHE_DIR", "SWABSIM_API_TOKEN", "SWABSIM_DASK_SCHEDULER")
    old = {k: os.environ.get(k) for k in keys}
    os.environ["SWABSIM_DATA_DIR"] = str(tmp_path_factory.mktemp("swabsim-data"))
    os.environ["SWABSIM_CACHE_DIR"] = cache
    _warm_long_job()
    os.environ.pop("SWABSIM_API_TOKEN", None)
    os.environ.pop("SWABSIM_DASK_SCHEDULER", None)
    yield os.environ["SWABSIM_DATA_DIR"]
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def local_cluster():
    """A Dask LocalCluster of one single-threaded worker process on loopback."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    )


@pytest.fixture(scope="session")
def cluster(service_env):
    c = local_cluster()
    yield c
    c.close()


def _pg_create() -> tuple[str, str]:
    import psycopg

    name = f"swabsim_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return name, PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"


def _pg_drop(name: str) -> None:
    import psycopg
    from swabsim.service.db import dispose_engines

    dispose_engines()
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def pg_url():
    name, url = _pg_create()
    yield url
    _pg_drop(name)


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def database_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'jobs.db'}"
    else:
        yield request.getfixturevalue("pg_url")


def make_config(tmp_path, database_url: str | None = None, **kw):
    data = tmp_path / "data"
    kw.setdefault("dask_scheduler", None)
    return load_config(
        Settings(data_dir=data), database_url=database_url or f"sqlite:///{data / 'swabsim.db'}", **kw
    )


def app_client(config, scheduler):
    """A TestClient context on an app using ``scheduler``; waits for the worker pool."""
    from fastapi.testclient import TestClient
    from swabsim.service.main import create_app

    app = create_app(config, scheduler=scheduler)

    class _Ctx:
        def __enter__(self):
            self.tc = TestClient(app).__enter__()
            assert app.state.swabsim.executor.wait_connected(60), "no Dask worker"
            return self.tc

        def __exit__(self, *exc):
            return self.tc.__exit__(*exc)

    return _Ctx()


@pytest.fixture
def api(cluster, database_url, tmp_path):
    """A TestClient on a fresh store (SQLite and PostgreSQL) and the session cluster."""
    with app_client(make_config(tmp_path, database_url), cluster.scheduler_address) as c:
        yield c


@pytest.fixture
def api_sqlite(cluster, tmp_path):
    with app_client(make_config(tmp_path), cluster.scheduler_address) as c:
        yield c
