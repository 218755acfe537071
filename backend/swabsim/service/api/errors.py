"""Error responses: every bad request is a 422 whose ``message`` names the field and the limit, with
pydantic's error list in ``detail`` (loc, msg, type, and the limit in ctx)."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..results import ArtifactIntegrityError

__all__ = ["FieldError", "format_errors", "install_error_handlers"]

log = logging.getLogger(__name__)

_PARSE_ERROR = "There was an error parsing the body"  # fastapi.routing's text for an undecodable body
_LIMIT_KEYS = ("ge", "gt", "le", "lt", "min_length", "max_length", "pattern", "expected")


class FieldError(Exception):
    """A request value that the parameter models accept but the anatomy or the server refuses."""

    def __init__(self, loc: tuple | list, message: str, type_: str = "value_error"):
        super().__init__(message)
        self.loc = list(loc)
        self.message = message
        self.type = type_


def _clean(err: dict) -> dict:
    out = {
        "loc": [p for p in err.get("loc", ()) if p != "__root__"],
        "msg": str(err.get("msg", "invalid")),
        "type": str(err.get("type", "value_error")),
    }
    ctx = err.get("ctx")
    if ctx:
        out["ctx"] = {
            k: (v if isinstance(v, (int, float, str, bool)) or v is None else str(v)) for k, v in ctx.items()
        }
    return out


def _field(loc: list) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path", "header")]
    return ".".join(parts) or "body"


def format_errors(errors: list[dict]) -> str:
    """One line: ``field: message [limit]`` for the first error (+N more)."""
    if not errors:
        return "invalid request"
    e = errors[0]
    msg = e["msg"]
    msg = msg.removeprefix("Value error, ")
    ctx = e.get("ctx") or {}
    limit = ", ".join(f"{k}={ctx[k]}" for k in _LIMIT_KEYS if k in ctx)
    field = _field(e["loc"])
    head = msg if (":" in msg.split(" ")[0]) else f"{field}: {msg}"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{head}{f' [{limit}]' if limit else ''}{more}"


def _response(errors: list[dict]) -> JSONResponse:
    return JSONResponse(status_code=422, content={"message": format_errors(errors), "detail": errors})


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError):
        return _response([_clean(e) for e in exc.errors()])

    @app.exception_handler(ValidationError)
    async def _pyd_validation(_request: Request, exc: ValidationError):
        return _response([_clean({**e, "loc": ("body", *e.get("loc", ()))}) for e in exc.errors()])

    @app.exception_handler(FieldError)
    async def _field_error(_request: Request, exc: FieldError):
        return _response([{"loc": exc.loc, "msg": exc.message, "type": exc.type}])

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        # FastAPI answers 400 "There was an error parsing the body" (undocumented, no message) for a
        # JSON body that is not UTF-8; make it the documented 422 that says what is wrong
        cause = exc.__cause__
        if exc.status_code == 400 and cause is not None and exc.detail == _PARSE_ERROR:
            msg = f"body: not valid JSON ({type(cause).__name__}: {str(cause)[:200]})"
            return _response([{"loc": ["body"], "msg": msg, "type": "json_invalid"}])
        return await http_exception_handler(request, exc)

    @app.exception_handler(ArtifactIntegrityError)
    async def _integrity(_request: Request, exc: ArtifactIntegrityError):
        log.error("%s", exc)
        return JSONResponse(status_code=500, content={"detail": str(exc)})


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the error codes a route can answer."""
    text = {
        400: (
            "The HTTP request itself is malformed, e.g. a request line or headers over the HTTP "
            "server's 16 kB limit (answered by the server before the API: no JSON body)."
        ),
        401: "Missing or wrong bearer token (when SWABSIM_API_TOKEN is set).",
        404: "No such job, anatomy or artifact.",
        409: "The job is not in a state that has this (e.g. no result before it succeeded).",
        413: "Request body over the size limit.",
        429: "Queue full (SWABSIM_MAX_QUEUED_PER_TOKEN or SWABSIM_MAX_QUEUED): nothing stored; see Retry-After.",
        500: "A stored result failed its integrity check.",
        503: "Not ready (database or workers unavailable).",
    }
    return {c: {"description": text[c]} for c in codes}
