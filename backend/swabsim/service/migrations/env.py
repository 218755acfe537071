"""Alembic environment of the swabsim job store.

Called by :func:`swabsim.service.db.migrate` with an open connection in ``config.attributes``, or
from the command line, where the URL comes from ``SWABSIM_DATABASE_URL`` (default: the SQLite file
in the data folder)."""

from __future__ import annotations

from alembic import context
from swabsim.service.models import metadata

config = context.config


def _run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=metadata,
        render_as_batch=connection.dialect.name == "sqlite",  # ALTER TABLE on SQLite
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:  # command line
    from logging.config import fileConfig

    from swabsim.service.core.config import load_config
    from swabsim.service.db import make_engine

    if config.config_file_name:
        fileConfig(config.config_file_name, disable_existing_loggers=False)
    engine = make_engine(load_config().database_url)
    with engine.begin() as conn:
        _run(conn)
