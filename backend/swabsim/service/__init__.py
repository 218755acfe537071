"""The swabsim service: a FastAPI REST API whose jobs run on a Dask worker pool and whose records live
in SQL (SQLite by default, PostgreSQL at scale).

Public names: :func:`create_app`, :class:`Client` (also ``swabsim.client.Client``) and
:func:`serve`. Everything else in this package is private.
"""

from __future__ import annotations

__all__ = ["Client", "create_app", "serve"]


def __getattr__(name):  # lazy: importing the client must not import FastAPI or Dask
    if name == "create_app":
        from .main import create_app

        return create_app
    if name == "Client":
        from .client import Client

        return Client
    if name == "serve":
        from .serve import serve

        return serve
    raise AttributeError(name)
