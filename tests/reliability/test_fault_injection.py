"""Fault injection (``scripts/fault_injection.py``): 50 mixed small jobs with fixed seeds on
``swabsim serve`` against an external ``dask scheduler`` and two ``dask worker`` processes on
loopback; the jobs run once undisturbed, then again while worker processes and the API are SIGKILLed
at seeded random moments (the API restarted each time). Every job reaches a terminal state, none is
lost or committed twice, and every succeeded result equals the undisturbed one bit for bit."""

from __future__ import annotations

import json

import fault_injection
import pytest


def _check(rep: dict) -> None:
    text = json.dumps(rep, indent=1)
    assert rep["lost"] == 0, text
    assert rep["jobs_in_store"] == rep["expected_in_store"], text
    assert sum(rep["states"].values()) == rep["jobs"], text  # all terminal
    assert rep["states"].get("succeeded") == rep["jobs"], text  # allowed-failures is above the kills
    assert rep["duplicates"] == 0 and rep["commits_logged"] == rep["jobs"], text
    assert rep["result_folders_not_one"] == 0, text
    assert rep["results_compared"] == rep["jobs"] and rep["results_equal"] == rep["jobs"], text
    assert fault_injection.ok(rep)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_50_jobs_survive_killed_workers_and_api_restarts(workdir):
    rep = fault_injection.run(
        workdir, n_jobs=50, seed=0, worker_kills=4, api_kills=2, timeout=400, log=lambda m: None
    )
    _check(rep)
    # the faults really happened while jobs were running: some jobs were claimed more than once
    assert rep["faults"]["worker_kills"] >= 2 and rep["faults"]["api_kills"] >= 1, rep["faults"]
    assert rep["faults"]["jobs_claimed_again"] >= 1, rep["attempts"]


@pytest.mark.benchmark
@pytest.mark.timeout(3600)
def test_full_fault_injection(workdir):
    """The documented run: ``scripts/fault_injection.py`` defaults (8 worker kills, 3 API kills)."""
    _check(fault_injection.run(workdir, n_jobs=50, seed=0, worker_kills=8, api_kills=3, timeout=1200))
