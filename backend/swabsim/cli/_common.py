"""Helpers shared by the command groups."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from ..studies.output import jsonable

__all__ = ["CLIError", "emit", "format_validation_error", "parse_vec3", "to_jsonable"]


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def parse_vec3(text: str, field: str) -> tuple[float, float, float]:
    """'X,Y,Z' (metres) -> tuple; CLIError naming the field otherwise."""
    parts = text.split(",")
    if len(parts) != 3:
        raise CLIError(f"{field}: expected X,Y,Z (three comma-separated numbers in metres), got {text!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise CLIError(f"{field}: expected numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise CLIError(f"{field}: coordinates must be finite, got {text!r}")
    return vals  # type: ignore[return-value]


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types (the studies layer's single definition)."""
    return jsonable(obj)


def emit(obj: Any, as_json: bool, text: str | None = None) -> None:
    if as_json:
        json.dump(to_jsonable(obj), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write((text if text is not None else json.dumps(to_jsonable(obj), indent=2)) + "\n")


def format_validation_error(exc) -> str:
    """First pydantic error as 'field: message' (one line)."""
    errs = exc.errors()
    if not errs:
        return str(exc)
    e = errs[0]
    loc = ".".join(str(p) for p in e.get("loc", ()) if p != "__root__") or "input"
    msg = e.get("msg", "invalid")
    ctx = e.get("ctx") or {}
    more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
        if ":" in msg.split(" ")[0]:
            return msg + more
    limit = ", ".join(
        f"{k}={v}" for k, v in ctx.items() if k in ("ge", "gt", "le", "lt", "min_length", "max_length")
    )
    return f"{loc}: {msg}{f' [{limit}]' if limit else ''}{more}"
