"""The backup and upgrade commands of docs/operations.md, run for real: an SQLite store backed up
(``sqlite3 .backup`` and the Python one-liner) while a writer is writing, restored with its data
folder, serves the same jobs and verified results; PostgreSQL through ``pg_dump -Fc`` and
``pg_restore``; ``alembic current / downgrade / upgrade`` with ``-c backend/swabsim/service/alembic.ini``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import threading
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ALEMBIC_INI = "backend/swabsim/service/alembic.ini"
BENT_TUBE_END = [0.07968329839687371, 0.0, 0.010490505249950155]
PG_ADMIN_URL = os.environ.get("SWABSIM_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/test")


def _head() -> str:
    from alembic.script import ScriptDirectory
    from swabsim.service.db import _alembic_config

    return ScriptDirectory.from_config(_alembic_config()).get_current_head()


def _alembic(url: str, *args: str) -> str:
    """The documented command line: ``SWABSIM_DATABASE_URL=... alembic -c <ini> ...``."""
    env = {**os.environ, "SWABSIM_DATABASE_URL": url}
    env.pop("SWABSIM_API_TOKEN", None)
    exe = Path(sys.executable).with_name("alembic")
    r = subprocess.run(
        [str(exe), "-c", ALEMBIC_INI, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout + r.stderr


def _store_with_a_result(data: Path):
    from swabsim.service import crud, db
    from swabsim.service.core.config import load_config
    from swabsim.service.worker import execute_job
    from swabsim.settings import Settings
    from swabsim.studies.params import SimulateParams

    cfg = load_config(
        Settings(data_dir=data), database_url=f"sqlite:///{data / 'swabsim.db'}", dask_scheduler=None
    )
    db.migrate(cfg.database_url)
    engine = db.get_engine(cfg.database_url)
    params = SimulateParams(
        anatomy="bent_tube", start=(0, 0, 0), end=BENT_TUBE_END, force=0.05, time_limit=0.1
    )
    row = crud.create_job(engine, "simulate", params.model_dump(mode="json"))
    assert execute_job(row["id"], cfg.database_url, str(cfg.results_dir)) == "succeeded"
    return cfg, engine, row["id"]


def _serve(data: Path):
    from fastapi.testclient import TestClient
    from swabsim.service.core.config import load_config
    from swabsim.service.main import create_app
    from swabsim.settings import Settings

    cfg = load_config(
        Settings(data_dir=data), database_url=f"sqlite:///{data / 'swabsim.db'}", dask_scheduler=None
    )
    return TestClient(create_app(cfg, scheduler="tcp://127.0.0.1:9"))


def test_sqlite_backup_while_writing_and_restore(tmp_path):
    import sqlite3

    from swabsim.service import crud, db

    live = tmp_path / "live"
    cfg, engine, done_id = _store_with_a_result(live)
    busy = crud.create_job(engine, "simulate", {"busy": True})
    crud.claim_job(engine, busy["id"], "r" * 32, "w")
    stop = threading.Event()
    writes = [0]

    def writer():  # a worker writing progress the whole time (its own pool, like another process)
        eng = db.make_engine(cfg.database_url)
        while not stop.is_set():
            crud.heartbeat(eng, busy["id"], "r" * 32, progress=0.5, message=f"step {writes[0]}")
            writes[0] += 1
        eng.dispose()

    t = threading.Thread(target=writer)
    t.start()
    backups = tmp_path / "backups"
    backups.mkdir()
    src = live / "swabsim.db"
    try:
        while writes[0] < 20:
            time.sleep(0.01)
        commands = [
            [
                sys.executable,
                "-c",
                "import sqlite3, sys; sqlite3.connect(sys.argv[1]).backup(sqlite3.connect(sys.argv[2]))",
                str(src),
                str(backups / "python.db"),
            ]
        ]
        if shutil.which("sqlite3"):
            commands.append(["sqlite3", str(src), f".backup '{backups / 'cli.db'}'"])
        for cmd in commands:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr
        with tarfile.open(backups / "swabsim-data.tgz", "w:gz") as tar:  # the data folder, after the store
            for sub in ("results", "uploads", "anatomies"):
                if (live / sub).exists():
                    tar.add(live / sub, arcname=sub)
    finally:
        stop.set()
        t.join(30)
    assert writes[0] > 20
    for copy in sorted(backups.glob("*.db")):
        with sqlite3.connect(copy) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok", copy
            assert conn.execute("SELECT count(*) FROM jobs").fetchone()[0] == 2, copy
        # restore: the copy and the data folder in a new place, served by the app
        restored = tmp_path / f"restored-{copy.stem}"
        restored.mkdir()
        shutil.copy(copy, restored / "swabsim.db")
        with tarfile.open(backups / "swabsim-data.tgz") as tar:
            tar.extractall(restored, filter="data")
        assert _head() in _alembic(f"sqlite:///{restored / 'swabsim.db'}", "current")
        with _serve(restored) as c:
            job = c.get(f"/api/v1/jobs/{done_id}").json()
            assert job["state"] == "succeeded"
            for path in ("result", "result/arrays", "result/trace"):  # hashes verified on read
                assert c.get(f"/api/v1/jobs/{done_id}/{path}").status_code == 200, path
            assert c.get(f"/api/v1/jobs/{busy['id']}").json()["state"] == "running"


def test_alembic_upgrade_and_downgrade_from_the_command_line(tmp_path):
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    head = _head()
    _alembic(url, "upgrade", "head")
    assert head in _alembic(url, "current")
    _alembic(url, "downgrade", "base")
    assert head not in _alembic(url, "current")
    _alembic(url, "upgrade", "head")
    assert head in _alembic(url, "current")
    # the service's own start-up migration is then a no-op on the same store
    from swabsim.service import db

    db.migrate(url)
    assert head in _alembic(url, "current")


def _pg(url: str, sql: str) -> None:
    import psycopg

    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute(sql)


@pytest.mark.postgres
def test_postgres_pg_dump_and_pg_restore(tmp_path):
    from sqlalchemy.engine import make_url
    from swabsim.service import crud, db

    if not (shutil.which("pg_dump") and shutil.which("pg_restore")):
        pytest.skip("pg_dump / pg_restore are not installed")
    base = PG_ADMIN_URL.rsplit("/", 1)[0]
    names = [f"swabsim_bk_{uuid.uuid4().hex[:10]}", f"swabsim_rs_{uuid.uuid4().hex[:10]}"]
    for n in names:
        _pg(PG_ADMIN_URL, f'CREATE DATABASE "{n}"')
    try:
        src, dst = f"{base}/{names[0]}", f"{base}/{names[1]}"
        db.migrate(src)
        engine = db.get_engine(src)
        ids = {crud.create_job(engine, "simulate", {"i": i})["id"] for i in range(5)}
        u = make_url(src)
        conn_args = ["-h", u.host or "127.0.0.1", "-p", str(u.port or 5432), "-U", u.username or "postgres"]
        dump = tmp_path / "swabsim.dump"
        with open(dump, "wb") as fh:
            r = subprocess.run(
                ["pg_dump", "-Fc", *conn_args, names[0]], stdout=fh, stderr=subprocess.PIPE, timeout=120
            )
        assert r.returncode == 0, r.stderr.decode()
        r = subprocess.run(
            ["pg_restore", *conn_args, "-d", names[1], "--no-owner", str(dump)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        rows, total = crud.list_jobs(db.get_engine(dst), limit=50)
        assert total == 5 and {r["id"] for r in rows} == ids
        assert _head() in _alembic(dst, "current")
        _alembic(dst, "upgrade", "head")  # nothing to do on a restored current store
    finally:
        db.dispose_engines()
        for n in names:
            _pg(PG_ADMIN_URL, f'DROP DATABASE IF EXISTS "{n}" WITH (FORCE)')
