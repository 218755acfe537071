"""docs/operations.md's configuration tables are the ones ``scripts/config_table.py`` generates from
the code (``swabsim.settings.Settings``, ``swabsim.service.core.config``, docker-compose.yml): every
variable with its default, and nothing that the code does not have."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "operations.md"


def _script():
    spec = importlib.util.spec_from_file_location("config_table", ROOT / "scripts" / "config_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_doc_has_the_generated_tables():
    ct = _script()
    block = ct.current_block(DOC.read_text())
    assert block is not None, "docs/operations.md lost its config-table block"
    assert block == ct.render(), "docs/operations.md is out of date: run scripts/config_table.py --write"


def test_every_setting_is_a_row_with_its_default():
    from swabsim.settings import Settings

    ct = _script()
    table = ct.current_block(DOC.read_text())
    rows = {m.group(1): m.group(2) for m in re.finditer(r"(?m)^\| `(SWABSIM_[A-Z_]+)` \| ([^|]+) \|", table)}
    names = {f"SWABSIM_{n.upper()}" for n in Settings.model_fields}
    assert names <= set(rows), names - set(rows)
    assert set(ct.READERS) == set(Settings.model_fields)  # a new setting needs its readers written down
    for name, field in Settings.model_fields.items():
        shown = rows[f"SWABSIM_{name.upper()}"]
        if field.default_factory is not None:
            assert name in ct.FACTORY_DEFAULTS
        elif field.default not in (None, ""):
            assert str(field.default).lower() in shown.lower(), (name, shown)
    # the resolved defaults are the code's
    placeholder = Settings(data_dir=Path("<data_dir>"), cache_dir=None, database_url=None)  # not from env
    assert f"`{placeholder.resolved_database_url}`" in rows["SWABSIM_DATABASE_URL"]
    assert f"`{placeholder.resolved_cache_dir}`" in rows["SWABSIM_CACHE_DIR"]


def test_the_service_config_comes_from_the_settings():
    """Every ServiceConfig field is a setting (so the table covers the service's configuration)."""
    from swabsim.service.core.config import ServiceConfig, load_config
    from swabsim.settings import Settings

    fields = {f.name for f in dataclasses.fields(ServiceConfig)}
    assert fields <= set(Settings.model_fields), fields - set(Settings.model_fields)
    cfg = load_config(Settings(data_dir=Path("/x"), api_token=None))  # not from the environment
    table = _script().current_block(DOC.read_text())
    for prop in ("results_dir", "uploads_dir", "cache_dir"):
        value = str(getattr(cfg, prop)).replace("/x", "<data_dir>")
        assert f"`ServiceConfig.{prop}` | `{value}`" in table, prop


def test_compose_variables_are_documented():
    ct = _script()
    table = ct.current_block(DOC.read_text())
    for var, how, _ in ct.compose_rows():
        assert f"| {var} | {how} |" in table
