"""The service's view of :class:`swabsim.settings.Settings`: the database URL normalised for the
installed drivers, the results folder, CORS origins, and a refusal of placeholder tokens."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...settings import Settings, get_settings

__all__ = ["ServiceConfig", "load_config", "normalise_database_url", "PLACEHOLDER_TOKENS", "MIN_TOKEN_LENGTH"]

PLACEHOLDER_TOKENS = frozenset({"changethis", "changeme", "change-me", "secret", "token", "password", "xxx"})
MIN_TOKEN_LENGTH = 16


def normalise_database_url(url: str) -> str:
    """``postgresql://`` and ``postgres://`` -> ``postgresql+psycopg://`` (psycopg 3 is the installed
    driver); everything else unchanged."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    return url


@dataclass(frozen=True)
class ServiceConfig:
    """Everything the API process and the workers need, resolved once.

    database_url: SQLAlchemy URL (driver explicit). data_dir: shared folder (results, uploads).
    dask_scheduler: external scheduler address or None (then a LocalCluster of ``workers`` processes).
    """

    database_url: str
    data_dir: Path
    dask_scheduler: str | None
    workers: int | None
    api_token: str | None
    cors_origins: tuple[str, ...]
    max_upload_bytes: int
    log_level: str
    log_json: bool

    @property
    def results_dir(self) -> Path:
        return self.data_dir / "results"

    @property
    def uploads_dir(self) -> Path:
        return self.data_dir / "uploads"

    @property
    def cache_dir(self) -> Path:
        return self.data_dir / "cache" / "service"


def load_config(settings: Settings | None = None, **overrides) -> ServiceConfig:
    """Build the config from settings (default: :func:`get_settings`); ``overrides`` replace fields.

    Raises ValueError for a placeholder or too short ``SWABSIM_API_TOKEN``."""
    s = settings or get_settings()
    values = dict(
        database_url=normalise_database_url(s.resolved_database_url),
        data_dir=Path(s.data_dir),
        dask_scheduler=s.dask_scheduler or None,
        workers=s.workers,
        api_token=s.api_token or None,
        cors_origins=tuple(o.strip() for o in s.cors_origins.split(",") if o.strip()),
        max_upload_bytes=int(s.max_upload_bytes),
        log_level=s.log_level,
        log_json=bool(s.log_json),
    )
    values.update(overrides)
    if "database_url" in overrides:
        values["database_url"] = normalise_database_url(values["database_url"])
    token = values["api_token"]
    if token is not None:
        if token.strip().lower() in PLACEHOLDER_TOKENS or len(token) < MIN_TOKEN_LENGTH:
            raise ValueError(
                f"SWABSIM_API_TOKEN: refusing a placeholder or short token (need >= {MIN_TOKEN_LENGTH} "
                "characters, e.g. `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
            )
    return ServiceConfig(**values)
