"""Dependencies of the routes, as ``Annotated`` aliases: the service state, the job store engine,
the executor, and the bearer-token check applied to every mutating request."""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine

from ..admission import set_owner
from ..core.config import ServiceConfig
from ..executor import Executor

__all__ = [
    "SAFE_METHODS",
    "ConfigDep",
    "EngineDep",
    "ServiceState",
    "StateDep",
    "check_token",
]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

_bearer = HTTPBearer(
    auto_error=False, description="SWABSIM_API_TOKEN, required by every mutating request when set."
)


@dataclass
class ServiceState:
    config: ServiceConfig
    engine: Engine
    executor: Executor
    metrics_registry: Any = None
    metrics_scrape_s: float = 0.0


def get_state(request: Request) -> ServiceState:
    return request.app.state.swabsim


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_engine_dep(state: StateDep) -> Engine:
    return state.engine


def get_config_dep(state: StateDep) -> ServiceConfig:
    return state.config


EngineDep = Annotated[Engine, Depends(get_engine_dep)]
ConfigDep = Annotated[ServiceConfig, Depends(get_config_dep)]


def _job_route(request: Request) -> bool:
    return request.url.path.startswith("/api/v1/jobs")


async def check_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """App-wide: when tokens are configured, every request whose method is not GET/HEAD/OPTIONS
    must carry ``Authorization: Bearer <token>``; compared in constant time. With named tokens
    (``SWABSIM_API_TOKENS``) the job routes need one for reads too. The token's name becomes the
    request's owner (:func:`swabsim.service.admission.current_owner`)."""
    config = request.app.state.swabsim.config
    tokens = config.tokens()
    set_owner(None)
    if not tokens:
        return
    given = (credentials.credentials if credentials is not None else "").encode("utf-8")
    name = None
    for candidate, secret in tokens.items():  # every token, in constant time each
        if hmac.compare_digest(given, secret.encode("utf-8")):
            name = candidate
    if request.method in SAFE_METHODS and not (config.named_tokens() and _job_route(request)):
        set_owner(name, restricted=config.named_tokens())  # an open read: a valid token names the caller
        return
    if name is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="authentication required: send 'Authorization: Bearer <SWABSIM_API_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    set_owner(name, restricted=config.named_tokens())
