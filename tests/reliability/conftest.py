"""Fixtures of the reliability tests (fuzzing, bad uploads, fault injection, load, data safety).

The harness and the full-length runs live in ``scripts/`` (``fault_injection.py``, ``load_test.py``,
``fuzz_api.py``, ``reliability_harness.py``); these tests import them and run bounded versions.
Tests marked ``benchmark`` (the full-length runs) are deselected by pyproject's ``-m 'not benchmark'``;
run them with ``pytest tests/reliability -m benchmark``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A folder for a run's data, cache and logs, with SWABSIM_DATA_DIR pointing into it."""
    monkeypatch.setenv("SWABSIM_DATA_DIR", str(tmp_path / "data"))
    for var in ("SWABSIM_API_TOKEN", "SWABSIM_DASK_SCHEDULER", "SWABSIM_DATABASE_URL"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path
