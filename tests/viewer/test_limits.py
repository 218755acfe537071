"""The viewer's limits and defaults are the API's: every input that mirrors a field of
``GET /api/v1/kinds`` has that field's range and default (the live API, started by the fixtures)."""

from __future__ import annotations

import httpx
import pytest
from swabsim_viewer._limits import API_FIELDS, DEFAULT_SOURCES, QUICK_LOOK


@pytest.fixture(scope="module")
def kinds_doc(api_url):
    r = httpx.get(f"{api_url}/api/v1/kinds", timeout=60)
    assert r.status_code == 200, r.text
    return {k["name"]: k for k in r.json()["kinds"]}


def test_the_viewer_limits_equal_the_api_limits_for_every_shared_field(viewer, kinds_doc):
    limits = viewer.limits()
    assert limits.source == "api"
    checked = 0
    for name, (kind, field) in API_FIELDS.items():
        api = kinds_doc[kind]["limits"][field]  # every mirrored field is published
        lim = limits[name]
        low = api["ge"] if "ge" in api else api["gt"]
        high = api["le"] if "le" in api else api["lt"]
        assert (lim.low, lim.high, lim.open_low) == (low, high, "gt" in api), (
            f"{name} vs {kind}.{field}: {api}"
        )
        checked += 1
    assert checked == len(API_FIELDS) >= 19


def test_the_viewer_defaults_are_the_api_defaults(viewer, kinds_doc):
    limits = viewer.limits()
    for key, (kind, field) in DEFAULT_SOURCES.items():
        assert limits.default(key) == kinds_doc[kind]["defaults"][field], key
    # the engine's time limit, not a copy of its own (the viewer used 5 s while the engine used 7 s)
    assert limits.default("simulate.time_limit") == kinds_doc["simulate"]["defaults"]["time_limit"]
    # the viewer's quick-look study sizes are within the API's limits
    for key, value in QUICK_LOOK.items():
        kind, field = key.split(".")
        api = kinds_doc[kind]["limits"].get(field)
        if api and not isinstance(value, list):
            assert api.get("ge", api.get("gt")) <= value <= api.get("le", api.get("lt")), key


def test_every_simulating_kind_takes_the_tissue_fields(viewer, kinds_doc):
    limits = viewer.limits()
    for kind in ("simulate", "optimize", "perturb", "sweep", "spans"):
        for field in ("tissue", "mucosa_modulus", "mucosa_thickness", "relaxation_time", "friction"):
            assert limits.accepts(kind, field), (kind, field)
        for field in ("swab_radius", "swab_modulus"):
            assert limits.accepts(kind, field), (kind, field)
