#!/usr/bin/env python3
"""The configuration tables of docs/operations.md, generated from the code:

- every ``SWABSIM_*`` variable: one row per field of :class:`swabsim.settings.Settings`, with its
  default (resolved the way the code resolves it, e.g. ``<data_dir>/swabsim.db``), what reads it
  (the service's :class:`~swabsim.service.core.config.ServiceConfig` field it becomes, or the other
  readers) and its description;
- the folders the service derives from ``SWABSIM_DATA_DIR`` (``ServiceConfig`` properties);
- the variables ``docker-compose.yml`` interpolates (required ``${VAR:?}`` or with a default).

    .venv/bin/python scripts/config_table.py                 # print the tables
    .venv/bin/python scripts/config_table.py --write         # update docs/operations.md in place
    .venv/bin/python scripts/config_table.py --check         # exit 1 if the doc is out of date

``tests/ops/test_config_docs.py`` runs the check.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "operations.md"
COMPOSE = ROOT / "docker-compose.yml"
START, END = "<!-- config-table:start (scripts/config_table.py) -->", "<!-- config-table:end -->"

#: defaults computed at run time (default_factory), described for any machine
FACTORY_DEFAULTS = {
    "data_dir": "the user data folder: `platformdirs.user_data_dir('swabsim')`, e.g. `~/.local/share/swabsim` (`/data` in the image)",
}

#: who reads each setting besides the API's ServiceConfig (the test checks this covers every field)
READERS = {
    "data_dir": "API, workers (results, uploads, anatomies), CLI",
    "cache_dir": "physics (propagators), anatomy (tissue, SDF grids)",
    "database_url": "API (workers get the URL with each task)",
    "dask_scheduler": "API, `swabsim sweep/optimize/...`",
    "workers": "API's LocalCluster, study CLI",
    "api_token": "API (auth, log redaction), workers (log redaction), CLI client, viewer",
    "api_tokens": "API (auth, per-token jobs, quotas and shares; log redaction), workers (log redaction)",
    "max_job_cost": "API (admission: 422 over it)",
    "max_queued_per_token": "API (admission: 429 over it)",
    "max_queued": "API (admission: 429 over it)",
    "api_url": "CLI client (`swabsim submit/jobs/result`), viewer (`--api` default)",
    "cors_origins": "API",
    "max_upload_bytes": "API (upload limit), anatomy import",
    "log_level": "API, workers, viewer",
    "log_json": "API, workers",
}

_INTERP = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}")


def env_name(field: str) -> str:
    from swabsim.settings import Settings

    return f"{Settings.model_config.get('env_prefix', '')}{field}".upper()


def _type(annotation) -> str:
    text = getattr(annotation, "__name__", None) or str(annotation)
    text = text.replace("typing.", "").replace("pathlib.", "").replace("NoneType", "None")
    return text.replace(" | ", " or ")  # a bar would end the table cell


def _default(name: str, field) -> str:
    from pydantic_core import PydanticUndefined
    from swabsim.settings import Settings

    if field.default_factory is not None:
        return FACTORY_DEFAULTS[name]
    # the documented defaults, whatever SWABSIM_* variables this process happens to have
    placeholder = Settings.model_construct(
        **{n: f.default for n, f in Settings.model_fields.items() if f.default_factory is None},
        data_dir=Path("<data_dir>"),
    )
    if field.default is None:
        resolved = getattr(placeholder, f"resolved_{name}", None)
        if resolved is not None:
            return f"`{resolved}`"
        return "unset"
    if field.default is PydanticUndefined:  # pragma: no cover - every setting has a default
        return "required"
    if field.default == "":
        return "empty"
    if isinstance(field.default, bool):
        return f"`{str(field.default).lower()}`"
    return f"`{field.default}`"


def _md(text: str | None) -> str:
    """A description as table-cell Markdown: words holding ``<placeholders>`` in backticks (else they
    read as HTML tags and vanish)."""
    return re.sub(r"(\S*<\w+>\S*?)(?=[.,;:]?(?:\s|$))", r"`\1`", text or "")


def settings_rows() -> list[tuple[str, str, str, str, str]]:
    """(variable, default, type, read by, meaning) for every Settings field."""
    from swabsim.service.core.config import ServiceConfig
    from swabsim.settings import Settings

    service_fields = {f.name for f in dataclasses.fields(ServiceConfig)}
    rows = []
    for name, field in Settings.model_fields.items():
        readers = READERS[name]
        if name in service_fields:
            readers += f"; `ServiceConfig.{name}`"
        rows.append(
            (
                f"`{env_name(name)}`",
                _default(name, field),
                f"`{_type(field.annotation)}`",
                readers,
                _md(field.description),
            )
        )
    return rows


def service_notes() -> list[str]:
    """What the service does to the values (from swabsim.service.core.config)."""
    from swabsim.service.core import config as c

    return [
        "`SWABSIM_DATABASE_URL`: `postgresql://` and `postgres://` become "
        f"`{c.normalise_database_url('postgresql://u@h/db').split('://')[0]}://` (psycopg 3); "
        "SQLite files get WAL, `synchronous=NORMAL` and a 30 s busy timeout.",
        f"`SWABSIM_API_TOKEN`: refused at start if shorter than {c.MIN_TOKEN_LENGTH} characters or a "
        f"placeholder ({', '.join(sorted(c.PLACEHOLDER_TOKENS))}).",
        "`SWABSIM_CORS_ORIGINS`: split on commas, blanks dropped; empty means no CORS middleware.",
        "`SWABSIM_DASK_SCHEDULER`: empty or unset means a LocalCluster of `SWABSIM_WORKERS` processes "
        "(default: the core count) inside `swabsim serve`.",
    ]


def derived_rows() -> list[tuple[str, str]]:
    """(ServiceConfig property, value) for the folders derived from the data folder."""
    from swabsim.service.core.config import ServiceConfig

    values = {f.name: None for f in dataclasses.fields(ServiceConfig)}
    values.update(
        data_dir=Path("<data_dir>"), database_url="", cors_origins=(), max_upload_bytes=0, log_json=True
    )
    cfg = ServiceConfig(**values)
    out = []
    for name, attr in sorted(vars(ServiceConfig).items()):
        if isinstance(attr, property):
            out.append((f"`ServiceConfig.{name}`", f"`{getattr(cfg, name)}`"))
    return out


def compose_rows(text: str | None = None) -> list[tuple[str, str, str]]:
    """(variable, required or default, used in services) for the interpolations of docker-compose.yml."""
    import yaml

    text = COMPOSE.read_text() if text is None else text
    found: dict[str, dict] = {}
    doc = yaml.safe_load(text)
    for svc, spec in (doc.get("services") or {}).items():
        for m in _INTERP.finditer(yaml.safe_dump(spec)):
            var, op, arg = m.group(1), m.group(2) or "", m.group(3) or ""
            e = found.setdefault(var, {"required": False, "default": None, "services": set()})
            e["services"].add(svc)
            if "?" in op:
                e["required"] = True
            elif "-" in op:
                e["default"] = arg
    rows = []
    for var in sorted(found):
        e = found[var]
        how = "**required**" if e["required"] else (f"`{e['default']}`" if e["default"] else "empty")
        rows.append((f"`{var}`", how, ", ".join(sorted(e["services"]))))
    return rows


def _table(header: tuple[str, ...], rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def render() -> str:
    parts = [
        START,
        "",
        "Every variable swabsim reads (prefix `SWABSIM_`, read by `swabsim.settings.Settings`):",
        "",
        _table(("variable", "default", "type", "read by", "meaning"), settings_rows()),
        "",
        "What the service makes of them (`swabsim.service.core.config`):",
        "",
        *[f"- {n}" for n in service_notes()],
        "",
        "Folders the service derives from the data folder:",
        "",
        _table(("property", "value"), derived_rows()),
        "",
        "Variables `docker-compose.yml` takes from the environment or `.env` (see `.env.example`):",
        "",
        _table(("variable", "default", "services"), compose_rows()),
        "",
        END,
    ]
    return "\n".join(parts)


def current_block(text: str) -> str | None:
    i, j = text.find(START), text.find(END)
    if i < 0 or j < 0:
        return None
    return text[i : j + len(END)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"replace the block in {DOC.relative_to(ROOT)}")
    ap.add_argument("--check", action="store_true", help="exit 1 if the block is out of date")
    args = ap.parse_args(argv)
    table = render()
    if not (args.write or args.check):
        print(table)
        return 0
    text = DOC.read_text()
    block = current_block(text)
    if block is None:
        print(f"{DOC}: no {START} ... {END} block", file=sys.stderr)
        return 1
    if args.check:
        if block != table:
            print(f"{DOC} is out of date: run scripts/config_table.py --write", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text.replace(block, table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
