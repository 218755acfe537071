"""The service's view of :class:`swabsim.settings.Settings`: the database URL normalised for the
installed drivers, the results folder, CORS origins, and a refusal of placeholder tokens."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ...settings import Settings, get_settings

__all__ = [
    "DEFAULT_TOKEN_NAME",
    "MIN_TOKEN_LENGTH",
    "PLACEHOLDER_TOKENS",
    "ServiceConfig",
    "load_config",
    "normalise_database_url",
    "parse_tokens",
]

PLACEHOLDER_TOKENS = frozenset({"changethis", "changeme", "change-me", "secret", "token", "password", "xxx"})
MIN_TOKEN_LENGTH = 16
DEFAULT_TOKEN_NAME = "default"
_TOKEN_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def _check_secret(variable: str, token: str) -> None:
    if token.strip().lower() in PLACEHOLDER_TOKENS or len(token) < MIN_TOKEN_LENGTH:
        raise ValueError(
            f"{variable}: refusing a placeholder or short token (need >= {MIN_TOKEN_LENGTH} "
            "characters, e.g. `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
        )


def parse_tokens(text: str) -> tuple[tuple[str, str], ...]:
    """``"alice:s3cret...,bob:..."`` -> ((name, secret), ...). Raises ValueError naming
    SWABSIM_API_TOKENS for a malformed entry, a bad or repeated name, or a weak or repeated secret."""
    out: list[tuple[str, str]] = []
    for entry in (e.strip() for e in (text or "").split(",")):
        if not entry:
            continue
        name, sep, secret = entry.partition(":")
        name, secret = name.strip(), secret.strip()
        if not sep or not _TOKEN_NAME.match(name):
            raise ValueError(
                "SWABSIM_API_TOKENS: each entry is name:token with a name of 1-64 letters, digits, "
                f"'_', '.' or '-' (got an entry starting {entry[:12]!r})"
            )
        _check_secret(f"SWABSIM_API_TOKENS ({name})", secret)
        if any(n == name for n, _ in out) or any(s == secret for _, s in out):
            raise ValueError(f"SWABSIM_API_TOKENS: name or token of {name!r} given twice")
        out.append((name, secret))
    return tuple(out)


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
    api_tokens: tuple[tuple[str, str], ...]
    max_job_cost: int
    max_queued_per_token: int
    max_queued: int
    cors_origins: tuple[str, ...]
    max_upload_bytes: int
    log_level: str
    log_json: bool

    def tokens(self) -> dict[str, str]:
        """name -> secret of every accepted token: ``SWABSIM_API_TOKENS``, plus ``SWABSIM_API_TOKEN``
        as the token named ``default``. Empty: no authentication."""
        out = dict(self.api_tokens)
        if self.api_token:
            out.setdefault(DEFAULT_TOKEN_NAME, self.api_token)
        return out

    def named_tokens(self) -> bool:
        """True when ``SWABSIM_API_TOKENS`` is set: every job route (reads too) needs a token, and a
        token sees and cancels only its own jobs."""
        return bool(self.api_tokens)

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
        api_tokens=s.api_tokens or "",
        max_job_cost=int(s.max_job_cost),
        max_queued_per_token=int(s.max_queued_per_token),
        max_queued=int(s.max_queued),
        cors_origins=tuple(o.strip() for o in s.cors_origins.split(",") if o.strip()),
        max_upload_bytes=int(s.max_upload_bytes),
        log_level=s.log_level,
        log_json=bool(s.log_json),
    )
    values.update(overrides)
    if "database_url" in overrides:
        values["database_url"] = normalise_database_url(values["database_url"])
    if isinstance(values["api_tokens"], str):
        values["api_tokens"] = parse_tokens(values["api_tokens"])
    else:
        values["api_tokens"] = tuple(tuple(t) for t in values["api_tokens"])
    token = values["api_token"]
    if token is not None:
        _check_secret("SWABSIM_API_TOKEN", token)
    for variable in ("max_job_cost", "max_queued_per_token", "max_queued"):
        if int(values[variable]) < 0:
            raise ValueError(f"SWABSIM_{variable.upper()}: must be >= 0 (0: no limit)")
    return ServiceConfig(**values)
