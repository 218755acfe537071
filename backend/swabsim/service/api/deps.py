"""Dependencies of the routes, as ``Annotated`` aliases: the service state, the job store engine,
the executor, and the bearer-token check applied to every mutating request."""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine

from ..core.config import ServiceConfig
from ..executor import Executor

__all__ = ["ServiceState", "StateDep", "EngineDep", "ConfigDep", "check_token", "SAFE_METHODS"]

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


def check_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """App-wide: when a token is configured, every request whose method is not GET/HEAD/OPTIONS
    must carry ``Authorization: Bearer <token>``; compared in constant time."""
    if request.method in SAFE_METHODS:
        return
    expected = request.app.state.swabsim.config.api_token
    if not expected:
        return
    given = credentials.credentials if credentials is not None else ""
    if not hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8")):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="authentication required: send 'Authorization: Bearer <SWABSIM_API_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
