"""Every numeric limit and default of the viewer's inputs, in one place, taken from the API.

The API publishes each job kind's parameter limits and defaults at ``GET /api/v1/kinds``; the viewer
reads it once per app (:meth:`Limits.from_api`) and every input of every tab is bounded and
initialised from it. Inputs that exist only in the viewer (pitch, yaw, offset, opacity, clip) and
the viewer's quick-look study sizes (:data:`QUICK_LOOK`: a browser tab runs 40-insertion sweeps,
not the CLI's 4000) are the viewer's own. Against an older API without ``/kinds``, the fallback table
below is used; nothing else in the viewer holds a limit or a default.

Limits are kept in SI (as the API gives them) with the unit and scale the GUI shows them in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

from swabsim.client import ApiError

__all__ = ["API_FIELDS", "DEFAULT_SOURCES", "FALLBACK", "QUICK_LOOK", "Limit", "Limits"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Limit:
    """The range of one input: ``low`` to ``high`` in SI; shown as ``value * scale`` in ``unit``."""

    low: float
    high: float
    unit: str = ""  #: the unit the GUI shows
    scale: float = 1.0  #: shown value = SI value * scale
    integer: bool = False
    open_low: bool = False  #: strictly above ``low`` (the API's ``gt``)

    @property
    def shown(self) -> tuple[float, float]:
        return self.low * self.scale, self.high * self.scale


#: viewer input name -> (job kind, field) of GET /api/v1/kinds it mirrors
API_FIELDS: dict[str, tuple[str, str]] = {
    "force": ("simulate", "force"),
    "pitch": ("simulate", "pitch_deg"),
    "yaw": ("simulate", "yaw_deg"),
    "time_limit": ("simulate", "time_limit"),
    "max_evaluations": ("optimize", "max_evaluations"),
    "starts": ("optimize", "starts"),
    "grid": ("perturb", "grid"),
    "span_deg": ("perturb", "span_deg"),
    "span_mm": ("perturb", "span_mm"),
    "samples": ("sweep", "samples"),
    "bins": ("sweep", "bins"),
    "force_min": ("sweep", "force_min"),
    "force_max": ("sweep", "force_max"),
    "mucosa_modulus": ("simulate", "mucosa_modulus"),
    "mucosa_thickness": ("simulate", "mucosa_thickness"),
    "relaxation_time": ("simulate", "relaxation_time"),
    "friction": ("simulate", "friction"),
    "swab_radius": ("simulate", "swab_radius"),
    "swab_modulus": ("simulate", "swab_modulus"),
    "speed": ("simulate", "speed"),
    "force_limit": ("simulate", "force_limit"),
    "abort_force": ("simulate", "abort_force"),
    "dwell": ("simulate", "dwell"),
}

#: the units the GUI shows the API's SI fields in: name -> (unit, scale from SI)
_SHOWN = {
    "force": ("N", 1.0),
    "pitch": ("deg", 1.0),
    "yaw": ("deg", 1.0),
    "force_min": ("N", 1.0),
    "force_max": ("N", 1.0),
    "time_limit": ("s", 1.0),
    "span_deg": ("deg", 1.0),
    "span_mm": ("mm", 1.0),
    "mucosa_modulus": ("kPa", 1e-3),
    "mucosa_thickness": ("mm", 1e3),
    "relaxation_time": ("s", 1.0),
    "friction": ("", 1.0),
    "swab_radius": ("mm", 1e3),
    "swab_modulus": ("GPa", 1e-9),
    "speed": ("mm/s", 1e3),
    "force_limit": ("N", 1.0),
    "abort_force": ("N", 1.0),
    "dwell": ("s", 1.0),
}

#: for an API without GET /api/v1/kinds (older servers) and the viewer's own inputs
FALLBACK: dict[str, Limit] = {
    "force": Limit(0.001, 1.0, "N"),
    "force_min": Limit(0.0, 1.0, "N", open_low=True),
    "force_max": Limit(0.0, 1.0, "N", open_low=True),
    "time_limit": Limit(0.0, 60.0, "s", open_low=True),
    "pitch": Limit(-89.0, 89.0, "deg"),
    "yaw": Limit(-89.0, 89.0, "deg"),
    "offset": Limit(0.0, 50.0, "mm"),
    "max_evaluations": Limit(10, 5000, integer=True),
    "starts": Limit(1, 64, integer=True),
    "grid": Limit(2, 200, integer=True),
    "span_deg": Limit(0.0, 30.0, "deg", open_low=True),
    "span_mm": Limit(0.0, 20.0, "mm", open_low=True),
    "samples": Limit(1, 100_000, integer=True),
    "bins": Limit(1, 100, integer=True),
    "opacity": Limit(0.0, 1.0),
    "clip": Limit(-200.0, 200.0, "mm"),
    "mucosa_modulus": Limit(0.0, 1e8, "kPa", 1e-3, open_low=True),
    "mucosa_thickness": Limit(0.0, 0.02, "mm", 1e3, open_low=True),
    "relaxation_time": Limit(0.0, 1e3, "s", open_low=True),
    "friction": Limit(0.0, 10.0),
    "swab_radius": Limit(0.0, 0.005, "mm", 1e3, open_low=True),
    "swab_modulus": Limit(0.0, 1e12, "GPa", 1e-9, open_low=True),
    "speed": Limit(0.0, 1.0, "mm/s", 1e3, open_low=True),
    "force_limit": Limit(0.0, 10.0, "N", open_low=True),
    "abort_force": Limit(0.0, 10.0, "N", open_low=True),
    "dwell": Limit(0.0, 5.0, "s"),
    "admittance_gain": Limit(0.0, 1e6, open_low=True),
}

#: the viewer's quick-look study sizes (a click in a tab should answer in seconds to minutes)
QUICK_LOOK: dict[str, Any] = {
    "optimize.max_evaluations": 60,
    "optimize.starts": 1,
    "perturb.grid": 5,
    "sweep.samples": 40,
    "sweep.bins": 5,
    "spans.samples": 40,
    "spans.thresholds": [0.015, 0.025, 0.05],
}

#: input default -> (kind, field) whose API default it takes
DEFAULT_SOURCES: dict[str, tuple[str, str]] = {
    "simulate.force": ("optimize", "force"),
    "simulate.time_limit": ("simulate", "time_limit"),
    "optimize.time_limit": ("optimize", "time_limit"),
    "study.time_limit": ("perturb", "time_limit"),
    "perturb.span_deg": ("perturb", "span_deg"),
    "perturb.span_mm": ("perturb", "span_mm"),
    "sweep.force_min": ("sweep", "force_min"),
    "sweep.force_max": ("sweep", "force_max"),
    "tissue": ("simulate", "tissue"),
    "mucosa_modulus": ("simulate", "mucosa_modulus"),
    "mucosa_thickness": ("simulate", "mucosa_thickness"),
    "relaxation_time": ("simulate", "relaxation_time"),
    "friction": ("simulate", "friction"),
    "swab_radius": ("simulate", "swab_radius"),
    "swab_modulus": ("simulate", "swab_modulus"),
    "controller": ("simulate", "controller"),
    "speed": ("simulate", "speed"),
    "force_limit": ("simulate", "force_limit"),
    "admittance": ("simulate", "admittance"),
    "abort_force": ("simulate", "abort_force"),
    "dwell": ("simulate", "dwell"),
}

_FALLBACK_DEFAULTS: dict[str, Any] = {
    "simulate.force": 0.08,
    "simulate.time_limit": 7.0,
    "optimize.time_limit": 7.0,
    "study.time_limit": 7.0,
    "perturb.span_deg": 3.0,
    "perturb.span_mm": 3.0,
    "sweep.force_min": 0.001,
    "sweep.force_max": 0.2,
    "tissue": "paper",
    "mucosa_modulus": None,
    "mucosa_thickness": None,
    "relaxation_time": None,
    "friction": None,
    "swab_radius": None,
    "swab_modulus": None,
    "controller": "constant-force",
    "speed": 0.05,
    "force_limit": None,
    "admittance": [0.5, 10.0, 20.0],
    "abort_force": None,
    "dwell": 0.0,
}


def _bounds(spec: dict) -> dict:
    """ge/gt/le/lt of a /kinds ``limits`` entry or a JSON-schema property (Optional unwrapped)."""
    if "anyOf" in spec:
        for alt in spec["anyOf"]:
            if alt.get("type") in ("number", "integer"):
                return {**_bounds(alt), "integer": alt.get("type") == "integer"}
        return {}
    out = {k: spec[k] for k in ("ge", "gt", "le", "lt") if spec.get(k) is not None}
    for key, name in (
        ("minimum", "ge"),
        ("exclusiveMinimum", "gt"),
        ("maximum", "le"),
        ("exclusiveMaximum", "lt"),
    ):
        if spec.get(key) is not None:
            out[name] = spec[key]
    if spec.get("type") == "integer":
        out["integer"] = True
    return out


class Limits:
    """The limits (:class:`Limit` by input name) and defaults (by input key) the viewer uses.

    ``source`` says where they came from: ``"api"`` (GET /api/v1/kinds) or ``"fallback"``."""

    def __init__(
        self,
        limits: dict[str, Limit],
        defaults: dict[str, Any],
        fields: dict[str, set[str]] | None,
        source: str,
    ):
        self.limits, self.defaults, self.source = limits, defaults, source
        self._fields = fields  #: kind -> the body fields its schema declares (None: unknown)

    @classmethod
    def fallback(cls) -> Limits:
        return cls(dict(FALLBACK), {**_FALLBACK_DEFAULTS, **QUICK_LOOK}, None, "fallback")

    @classmethod
    def from_kinds(cls, doc: dict) -> Limits:
        """From the document of GET /api/v1/kinds."""
        kinds = {k["name"]: k for k in doc.get("kinds", [])}
        limits = dict(FALLBACK)
        for name, (kind, field) in API_FIELDS.items():
            k = kinds.get(kind)
            if k is None:
                continue
            spec = (k.get("limits") or {}).get(field)
            if spec is None:
                spec = (k.get("params_schema") or {}).get("properties", {}).get(field)
            b = _bounds(spec) if spec else {}
            if not b:
                continue
            base = FALLBACK.get(name, Limit(-math.inf, math.inf))
            low = b.get("ge", b.get("gt", base.low))
            high = b.get("le", b.get("lt", base.high))
            unit, scale = _SHOWN.get(name, (base.unit, base.scale))
            integer = bool(b.get("integer", base.integer))
            if integer:
                low, high = int(low), int(high)
            limits[name] = replace(
                base,
                low=low,
                high=high,
                unit=unit,
                scale=scale,
                integer=integer,
                open_low="gt" in b and "ge" not in b,
            )
        defaults = {**_FALLBACK_DEFAULTS, **QUICK_LOOK}
        for key, (kind, field) in DEFAULT_SOURCES.items():
            k = kinds.get(kind)
            if k is not None and field in (k.get("defaults") or {}):
                defaults[key] = k["defaults"][field]
        fields = {
            name: set((k.get("params_schema") or {}).get("properties", {})) | set(k.get("defaults") or {})
            for name, k in kinds.items()
        }
        return cls(limits, defaults, fields, "api")

    @classmethod
    def from_api(cls, client) -> Limits:
        """GET /api/v1/kinds through ``client``; the fallback table when the API answers with an error
        (an older API has no such route). An unreachable API raises (and nothing is cached)."""
        try:
            doc = client.kinds()
        except ApiError as exc:  # an older API (404): the viewer still works, with the fallback table
            log.info("GET /api/v1/kinds unavailable (%s): the viewer's fallback limits are used", exc)
            return cls.fallback()
        return cls.from_kinds(doc)

    def __getitem__(self, name: str) -> Limit:
        return self.limits[name]

    def default(self, key: str):
        return self.defaults[key]

    def accepts(self, kind: str, field: str) -> bool | None:
        """Whether the API's ``kind`` body declares ``field`` (None: not known, no /kinds)."""
        if self._fields is None or kind not in self._fields:
            return None
        return field in self._fields[kind]
