"""Fixtures of the reliability tests (fuzzing, bad uploads, fault injection, load, data safety),
and the upload helpers the bad-upload and regression tests share (``from .conftest import ...``).

The harness and the full-length runs live in ``scripts/`` (``fault_injection.py``, ``load_test.py``,
``fuzz_api.py``, ``reliability_harness.py``); these tests import them and run bounded versions.
Tests marked ``benchmark`` (the full-length runs) are deselected by pyproject's ``-m 'not benchmark'``;
run them with ``pytest tests/reliability -m benchmark``.
"""

from __future__ import annotations

import secrets
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

#: the API token of :func:`offline_app`, and the header that sends it
TOKEN = secrets.token_urlsafe(24)
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A folder for a run's data, cache and logs, with SWABSIM_DATA_DIR pointing into it."""
    monkeypatch.setenv("SWABSIM_DATA_DIR", str(tmp_path / "data"))
    for var in ("SWABSIM_API_TOKEN", "SWABSIM_DASK_SCHEDULER", "SWABSIM_DATABASE_URL"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


@pytest.fixture(scope="module")
def offline_app(tmp_path_factory):
    """The app with a token (:data:`TOKEN`) on a fresh data folder and no reachable scheduler:
    nothing runs, and refusals happen before anything is queued, so no worker is needed."""
    from fastapi.testclient import TestClient
    from swabsim.service.core.config import load_config
    from swabsim.service.main import create_app
    from swabsim.settings import Settings

    data = tmp_path_factory.mktemp("offline") / "data"
    cfg = load_config(
        Settings(data_dir=data),
        database_url=f"sqlite:///{data / 'swabsim.db'}",
        dask_scheduler=None,
        api_token=TOKEN,
    )
    with TestClient(create_app(cfg, scheduler="tcp://127.0.0.1:9")) as c:
        yield c


def binary_stl(tris, header: bytes = b"swabsim test", count: int | None = None) -> bytes:
    """Triangles (n x 3 x 3) as binary STL; ``count``: the face count the header claims."""
    tris = np.asarray(tris, np.float32).reshape(-1, 3, 3)
    out = bytearray(header.ljust(80, b" ")) + struct.pack("<I", len(tris) if count is None else count)
    for t in tris:
        out += struct.pack("<3f", 0, 0, 0) + t.astype("<f4").tobytes() + b"\x00\x00"
    return bytes(out)


def box_triangles(extents=(0.02, 0.03, 0.05)) -> np.ndarray:
    """A closed box of ``extents`` (m) as triangles (12 x 3 x 3): a valid mesh, 5 cm across."""
    import trimesh

    m = trimesh.creation.box(extents=extents)
    return m.vertices[m.faces]
