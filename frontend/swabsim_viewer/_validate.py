"""Validation of every value a user types or drags in the viewer, before anything reaches the API.

Each check returns the clean value or raises :class:`InputError`, whose text names the input, the
value and the allowed range, and is shown in the tab's message area. The API validates again (its
422 messages are shown the same way): the viewer's checks only make the common mistakes cheap.
"""

from __future__ import annotations

import math
import re

__all__ = ["LIMITS", "InputError", "check_int", "check_number", "checked", "parse_list", "parse_vec3_mm"]


class InputError(ValueError):
    """A refused input; ``str(exc)`` is the message shown to the user."""


LIMITS = {
    # name: (low, high, unit shown, scale from SI to the shown unit)
    "force": (0.001, 0.2, "N"),
    "time_limit": (0.1, 60.0, "s"),
    "pitch": (-89.0, 89.0, "deg"),
    "yaw": (-89.0, 89.0, "deg"),
    "offset": (0.0, 50.0, "mm"),
    "max_evaluations": (10, 5000, ""),
    "starts": (1, 64, ""),
    "grid": (2, 200, ""),
    "span_deg": (0.1, 30.0, "deg"),
    "span_mm": (0.1, 20.0, "mm"),
    "samples": (1, 100_000, ""),
    "bins": (1, 100, ""),
    "opacity": (0.0, 1.0, ""),
    "clip": (-200.0, 200.0, "mm"),
}


def _fmt(x: float) -> str:
    return f"{x:g}"


def check_number(label: str, value, low: float, high: float, unit: str = "") -> float:
    """``value`` as a float in [low, high]; NaN, infinity, non-numbers and out-of-range values are
    refused with a message such as ``Force: 5 N is out of range (0.001 to 0.2 N)``."""
    u = f" {unit}" if unit else ""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{label}: {value!r} is not a number") from None
    if math.isnan(x):
        raise InputError(f"{label}: NaN is not a number (allowed {_fmt(low)} to {_fmt(high)}{u})")
    if math.isinf(x):
        raise InputError(f"{label}: infinity is out of range ({_fmt(low)} to {_fmt(high)}{u})")
    if not low <= x <= high:
        raise InputError(f"{label}: {_fmt(x)}{u} is out of range ({_fmt(low)} to {_fmt(high)}{u})")
    return x


def check_int(label: str, value, low: int, high: int) -> int:
    x = check_number(label, value, low, high)
    if x != int(x):
        raise InputError(f"{label}: {_fmt(x)} is not a whole number")
    return int(x)


def checked(name: str, label: str, value):
    """:func:`check_number` (or :func:`check_int`) against the range ``LIMITS[name]``."""
    low, high, unit = LIMITS[name]
    if isinstance(low, int) and isinstance(high, int):
        return check_int(label, value, low, high)
    return check_number(label, value, low, high, unit)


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
