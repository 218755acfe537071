"""Engines for the job store: SQLite (WAL, busy timeout) or PostgreSQL (psycopg 3), and the Alembic
migrations that create and upgrade its tables.

Engines are cached per (process, URL): the API and every Dask worker process keep one pool each.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url

__all__ = ["SQLITE_BUSY_TIMEOUT_MS", "dispose_engines", "get_engine", "is_sqlite", "make_engine", "migrate"]

log = logging.getLogger(__name__)

SQLITE_BUSY_TIMEOUT_MS = 30_000
_MIGRATIONS = Path(__file__).with_name("migrations")
_lock = threading.Lock()
_engines: dict[tuple[int, str], Engine] = {}


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def make_engine(url: str) -> Engine:
    """A new engine. SQLite files get WAL journaling, ``synchronous=NORMAL`` and a 30 s busy timeout
    on every connection, so that the API and the worker processes can write concurrently."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            u,
            connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000.0, "check_same_thread": False},
            pool_size=8,
            max_overflow=16,
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record):  # pragma: no cover - exercised by every test
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    return create_engine(u, pool_pre_ping=True, pool_size=5, max_overflow=10)


def get_engine(url: str) -> Engine:
    """The cached engine of ``url`` for this process (a forked child gets its own)."""
    key = (os.getpid(), url)
    with _lock:
        eng = _engines.get(key)
        if eng is None:
            eng = _engines[key] = make_engine(url)
        return eng


def dispose_engines() -> None:
    with _lock:
        for (pid, _url), eng in list(_engines.items()):
            if pid == os.getpid():
                eng.dispose()
        _engines.clear()


@functools.cache
def _alembic_config():
    cfg = Config(str(Path(__file__).with_name("alembic.ini")))
    cfg.set_main_option("script_location", str(_MIGRATIONS))
    return cfg


def migrate(url: str, revision: str = "head") -> None:
    """Bring the job store at ``url`` to ``revision`` (``alembic upgrade``)."""
    engine = get_engine(url)
    cfg = _alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        try:
            command.upgrade(cfg, revision)
        finally:
            cfg.attributes.pop("connection", None)
    log.info("job store at revision %s", revision)


def check(url: str) -> None:
    """Raises if the database cannot be reached."""
    with get_engine(url).connect() as conn:
        conn.execute(text("SELECT 1"))
