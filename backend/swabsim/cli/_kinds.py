"""Command-line flags generated from a job kind's parameter model (the job-kind table,
:mod:`swabsim.studies.kinds`): one flag per field, named after it (``swab_radius`` ->
``--swab-radius``), typed, with the field's unit, range and default in its help. Nothing is
defaulted here: a flag that is not given leaves the model's default, so the CLI, the REST API and
Python share one set of defaults and limits.

Field types: numbers, strings and ``Literal`` choices take one value; ``Vec3`` points take ``X,Y,Z``
(metres); lists of numbers or choices take a comma list; a ``bool`` defaulting to true becomes a
switch that turns it off. A few names are kept from before the table (contracts): ``--pitch``,
``--yaw``, ``--linear-objective`` (log_objective off), ``--no-path-check`` (check_path off), and
``--forces paper``. Fields holding a nested path (``initial``, ``center``, ``optimized``) are left to
the command (``--start/--end/--pitch/--yaw``, ``--center-from``, ``--optimized FILE``).
"""

from __future__ import annotations

import argparse
import types
import typing
from typing import Any, Literal

from pydantic import BaseModel

from ..studies.params import CONTROLLER_FIELDS, EngineOptions, PathSpec
from ._common import CLIError, parse_vec3

__all__ = ["PAPER_FORCES", "add_model_flags", "flag_name", "model_values"]

PAPER_FORCES = "0.02,0.04,0.06,0.08,0.10,0.12,0.14,0.16,0.18"

#: flags whose names predate the table (contracts)
FLAG_NAMES = {
    "pitch_deg": "--pitch",
    "yaw_deg": "--yaw",
    "log_objective": "--linear-objective",
    "check_path": "--no-path-check",
}
#: named values a flag accepts besides numbers
NAMED_VALUES = {"forces": {"paper": PAPER_FORCES}}

_ENGINE_GROUPS = {
    "tissue": (
        "tissue",
        "mucosa_modulus",
        "mucosa_thickness",
        "relaxation_time",
        "friction",
        "contact_scheme",
    ),
    "swab": ("swab_radius", "swab_modulus", "length", "nodes"),
    "controller": CONTROLLER_FIELDS,
}
#: three numbers that are not a point (metavar, what they are)
TRIPLES = {"admittance": ("M,B,K", "mass kg, damping N s/m, stiffness N/m")}


def flag_name(field: str) -> str:
    return FLAG_NAMES.get(field, "--" + field.replace("_", "-"))


def _strip_optional(tp):
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return tp


def _base(tp):
    """The plain type behind Annotated[...]."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _kind_of(tp) -> tuple[str, Any]:
    """("scalar", type) | ("choice", values) | ("vec3", None) | ("list", item kind) | ("bool", None) |
    ("other", None)."""
    tp = _base(_strip_optional(tp))
    if tp is bool:
        return "bool", None
    if tp in (int, float, str):
        return "scalar", tp
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "choice", typing.get_args(tp)
    if origin is tuple and len(typing.get_args(tp)) == 3:
        return "vec3", None
    if origin is list:
        item = _base(typing.get_args(tp)[0])
        if typing.get_origin(item) is Literal:
            return "list", ("choice", typing.get_args(item))
        if item in (int, float):
            return "list", ("scalar", item)
    return "other", None


def _help(f, default) -> str:
    text = (f.description or "").rstrip(".")
    extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
    unit = extra.get("unit", "")
    parts = []
    lims = {}
    for m in f.metadata:
        for k in ("ge", "gt", "le", "lt"):
            if getattr(m, k, None) is not None:
                lims[k] = getattr(m, k)
    ops = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    if lims:
        parts.append(", ".join(f"{ops[k]} {v:g}" for k, v in lims.items()))
    if default is not None and default is not ...:
        parts.append(f"default {default}")
    elif not f.is_required() and "null:" not in text:  # (else the description says what null means)
        parts.append("default: the preset's / anatomy's" if unit else "default: none")
    tail = f" ({'; '.join(parts)})" if parts else ""
    return (text + tail).replace("%", "%%")


def add_model_flags(
    parser: argparse.ArgumentParser,
    model: type[BaseModel],
    *,
    skip: tuple[str, ...] = (),
    group_title: str | None = None,
    taken: set[str] | None = None,
) -> list[str]:
    """Add a flag for every field of ``model`` that the command line can express (see the module
    docstring); returns the field names given flags. ``taken``: flags already on the parser."""
    taken = taken if taken is not None else set()
    groups: dict[str, argparse._ArgumentGroup] = {}

    def group(name: str):
        if name not in groups:
            groups[name] = parser.add_argument_group(name)
        return groups[name]

    added = []
    for name, f in model.model_fields.items():
        if name in skip:
            continue
        kind, info = _kind_of(f.annotation)
        if kind == "other":
            continue
        default = None if f.is_required() else f.get_default(call_default_factory=True)
        flag = flag_name(name)
        if kind == "bool" and default and name not in FLAG_NAMES:
            flag = "--no-" + name.replace("_", "-")  # a switch that turns an on-by-default option off
        if flag in taken:
            continue
        if name in EngineOptions.model_fields:
            title = next((g for g, names in _ENGINE_GROUPS.items() if name in names), "engine")
        elif name in PathSpec.model_fields:
            title = "path"
        else:
            title = group_title or model.__name__.removesuffix("Params").lower()
        g = group(title)
        dest = f"p_{name}"
        helptext = _help(f, default)
        if kind == "bool":
            if default:  # a switch that turns it off
                off = f"turn off: {(f.description or name).rstrip('.')}".replace("%", "%%")
                g.add_argument(flag, dest=dest, action="store_false", default=None, help=off)
            else:
                g.add_argument(flag, dest=dest, action="store_true", default=None, help=helptext)
        elif kind == "scalar":
            meta = "DEG" if name.endswith("_deg") else {int: "N", float: "X", str: "NAME"}[info]
            conv = float if info is float and name not in NAMED_VALUES else info
            g.add_argument(flag, dest=dest, type=conv, default=None, metavar=meta, help=helptext)
        elif kind == "choice":
            g.add_argument(flag, dest=dest, default=None, choices=list(info), help=helptext)
        elif kind == "vec3":
            meta = TRIPLES.get(name, ("X,Y,Z",))[0]
            g.add_argument(flag, dest=dest, default=None, metavar=meta, help=helptext)
        elif kind == "list":
            named = "|".join(NAMED_VALUES.get(name, {}))
            meta = "V1,V2,.." + (f"|{named}" if named else "")
            g.add_argument(flag, dest=dest, default=None, metavar=meta, help=helptext)
        taken.add(flag)
        added.append(name)
    return added


def _floats(text: str, field: str, conv=float) -> list:
    try:
        vals = [conv(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{field}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise CLIError(f"{field}: expected at least one number")
    return vals


def model_values(args: argparse.Namespace, model: type[BaseModel]) -> dict:
    """The fields of ``model`` given on the command line (flags added by :func:`add_model_flags`),
    converted: ``{field: value}``; fields not given are absent (the model's defaults apply)."""
    out: dict = {}
    for name, f in model.model_fields.items():
        value = getattr(args, f"p_{name}", None)
        if value is None:
            continue
        kind, info = _kind_of(f.annotation)
        if kind == "vec3" and name in TRIPLES:
            value = _floats(value, name)
            if len(value) != 3:
                raise CLIError(
                    f"{name}: expected {TRIPLES[name][0]} ({TRIPLES[name][1]}), got {len(value)} numbers"
                )
            value = tuple(value)
        elif kind == "vec3":
            value = parse_vec3(value, name)
        elif kind == "list":
            value = NAMED_VALUES.get(name, {}).get(value, value)
            if info[0] == "choice":
                value = [v.strip() for v in value.split(",") if v.strip()]
            else:
                value = _floats(value, name, info[1])
        out[name] = value
    return out
