"""Fixtures of the study tests: small, fast engine settings on the analytic bent tube, and one Dask
LocalCluster (2 worker processes) shared by the tests that compare in-process and distributed runs.

Tests marked ``benchmark`` (full-size studies) are skipped unless selected with ``-m benchmark``."""

from __future__ import annotations

import pytest

#: engine options that keep a test insertion to a few tenths of a second
FAST = {"anatomy": "bent_tube", "nodes": 11, "time_limit": 1.5}

#: the bent tube's centre line (nostril centre -> target centre), reaches at 0.08 N
CENTER = {"start": (0.0, 0.0, 0.0), "end": (0.07968329839687371, 0.0, 0.010490505249950155)}

#: the keys of every force bin of a sweep's summary
SWEEP_BIN_KEYS = {
    "force_min_N",
    "force_max_N",
    "n",
    "success_rate",
    "ci_low",
    "ci_high",
    "contact_force_quartiles_N",
}


def simulate_alone(params, start, end, force: float = 0.08):
    """One insertion by itself (``simulate``), on the engine options of a study's ``params``: what a
    line of that study must equal whatever batch it ran in."""
    from swabsim.physics import simulate
    from swabsim.studies.parallel import engine_options, setup

    _, field, target, swab, contact = setup(engine_options(params))
    return simulate(
        start,
        end,
        force,
        field=field,
        target=target,
        swab=swab,
        contact=contact,
        dt=params.dt,
        time_limit=params.time_limit,
        record_trace=False,
    )


def pytest_collection_modifyitems(config, items):
    if "benchmark" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="full-size study: run with -m benchmark (or `swabsim bench`)")
    for item in items:
        if "benchmark" in item.keywords and "tests/studies" in str(item.fspath).replace("\\", "/"):
            item.add_marker(skip)


@pytest.fixture(scope="session")
def dask_client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        host="127.0.0.1",
        scheduler_kwargs={"dashboard": False},
    )
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()
