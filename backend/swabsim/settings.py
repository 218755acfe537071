"""Every configuration variable swabsim reads, in one place (environment prefix ``SWABSIM_``).

Library code asks :func:`get_settings` instead of reading ``os.environ``; the docs' configuration
table is generated from this class (``swabsim config --json``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import platformdirs
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "get_settings", "reset_settings"]


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWABSIM_", extra="ignore")

    data_dir: Path = Field(
        default_factory=lambda: Path(platformdirs.user_data_dir("swabsim")),
        description="Folder for imported/built anatomies, job results and the SQLite database.",
    )
    cache_dir: Path | None = Field(
        default=None,
        description="Folder for caches (propagators, SDF grids). Default: <data_dir>/cache.",
    )
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL of the job store. Default: sqlite:///<data_dir>/swabsim.db.",
    )
    dask_scheduler: str | None = Field(
        default=None,
        description="Address of an existing Dask scheduler (tcp://host:8786). Default: a LocalCluster.",
    )
    workers: int | None = Field(default=None, description="LocalCluster worker processes. Default: cores.")
    api_token: str | None = Field(
        default=None, description="Bearer token required by every mutating endpoint when set."
    )
    api_tokens: str = Field(
        default="",
        description=(
            "Named bearer tokens, 'name:token,name:token': each client's jobs, quota and share are its own."
        ),
    )
    max_job_cost: int = Field(
        default=200_000_000,
        description="Largest job the API accepts, in insertion-steps (insertions x ceil(time_limit/dt)).",
    )
    max_queued_per_token: int = Field(
        default=200, description="Unfinished (queued or running) jobs one token may have; then 429."
    )
    max_queued: int = Field(default=1000, description="Unfinished jobs on the whole service; then 429.")
    api_url: str = Field(
        default="http://127.0.0.1:8000", description="Where the CLI client and viewer find the API."
    )
    cors_origins: str = Field(default="", description="Comma-separated allowed CORS origins (empty: none).")
    max_upload_bytes: int = Field(default=64 * 1024 * 1024, description="Largest accepted upload, bytes.")
    log_level: str = Field(default="INFO", description="Log level of the service and workers.")
    log_json: bool = Field(default=True, description="Service logs as JSON lines.")

    @property
    def resolved_cache_dir(self) -> Path:
        return self.cache_dir if self.cache_dir is not None else self.data_dir / "cache"

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_dir / 'swabsim.db'}"


@functools.lru_cache(maxsize=1)
def _cached(_env_key: tuple) -> Settings:
    return Settings()


def get_settings() -> Settings:
    """Current settings; re-read whenever a ``SWABSIM_*`` variable changes."""
    key = tuple(sorted((k, v) for k, v in os.environ.items() if k.startswith("SWABSIM_")))
    return _cached(key)


def reset_settings() -> None:
    _cached.cache_clear()
