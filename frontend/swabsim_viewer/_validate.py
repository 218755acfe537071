"""Validation of every value a user types or drags in the viewer, before anything reaches the API.

Each check returns the clean value or raises :class:`InputError`, whose text names the input, the
value and the allowed range, and is shown in the tab's message area. The API validates again (its
422 messages are shown the same way): the viewer's checks only make the common mistakes cheap.
"""

from __future__ import annotations

import math
import re

from ._limits import Limit, Limits

__all__ = ["InputError", "check_int", "check_limit", "check_number", "checked", "parse_list", "parse_vec3_mm"]


class InputError(ValueError):
    """A refused input; ``str(exc)`` is the message shown to the user."""


def _fmt(x: float) -> str:
    return f"{x:g}"


def check_number(label: str, value, low: float, high: float, unit: str = "", open_low: bool = False) -> float:
    """``value`` as a float in [low, high] (``open_low``: in (low, high]); NaN, infinity, non-numbers
    and out-of-range values are refused with a message such as
    ``Force: 5 N is out of range (0.001 to 1 N)``."""
    u = f" {unit}" if unit else ""
    span = f"{'above ' if open_low else ''}{_fmt(low)} to {_fmt(high)}{u}"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{label}: {value!r} is not a number") from None
    if math.isnan(x):
        raise InputError(f"{label}: NaN is not a number (allowed {span})")
    if math.isinf(x):
        raise InputError(f"{label}: infinity is out of range ({span})")
    if not (low < x if open_low else low <= x) or not x <= high:
        raise InputError(f"{label}: {_fmt(x)}{u} is out of range ({span})")
    return x


def check_int(label: str, value, low: int, high: int) -> int:
    x = check_number(label, value, low, high)
    if x != int(x):
        raise InputError(f"{label}: {_fmt(x)} is not a whole number")
    return int(x)


def check_limit(label: str, value, limit: Limit):
    """``value`` (in the unit shown) checked against ``limit`` (whose bounds are SI)."""
    if limit.integer:
        return check_int(label, value, int(limit.low), int(limit.high))
    low, high = limit.shown
    return check_number(label, value, low, high, limit.unit, limit.open_low)


def checked(name: str, label: str, value, limits: Limits | None = None):
    """:func:`check_limit` against ``limits[name]`` (the API's limits when given; the fallback table
    of :mod:`._limits` otherwise)."""
    return check_limit(label, value, (limits or Limits.fallback())[name])


_SPLIT = re.compile(r"[,\s;]+")


def parse_vec3_mm(label: str, text: str, bound_mm: float = 1000.0) -> tuple[float, float, float]:
    """``"x, y, z"`` in mm -> metres (3,). Refuses a wrong count, NaN, infinity and |coordinate| over
    ``bound_mm`` (the API's coordinate limit is 1 m)."""
    parts = [p for p in _SPLIT.split(str(text).strip()) if p]
    if len(parts) != 3:
        raise InputError(f"{label}: give three coordinates in mm, like '1.5, 0, -2' (got {text!r})")
    out = [check_number(f"{label} {axis}", p, -bound_mm, bound_mm, "mm") for axis, p in zip("xyz", parts)]
    return (out[0] / 1e3, out[1] / 1e3, out[2] / 1e3)


def parse_list(
    label: str, text: str, low: float, high: float, unit: str = "", max_items: int = 8
) -> list[float]:
    """A comma-separated list of numbers, each in [low, high]."""
    parts = [p for p in _SPLIT.split(str(text).strip()) if p]
    if not parts:
        raise InputError(f"{label}: give at least one value")
    if len(parts) > max_items:
        raise InputError(f"{label}: at most {max_items} values (got {len(parts)})")
    return [check_number(label, p, low, high, unit) for p in parts]
