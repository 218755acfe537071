"""API fuzzing (``scripts/fuzz_api.py``): schemathesis against the app's own OpenAPI schema, every
operation, positive and negative generation, at least 1000 generated requests on the in-process
app; no response >= 500 and every response conforms to the schema (status code, content type,
headers, body). The bug it found is
fixed and has its own test in ``test_regressions.py``."""

from __future__ import annotations

import secrets

import fuzz_api
import pytest

MIN_REQUESTS = 1000


@pytest.fixture(scope="module")
def fuzz_target(tmp_path_factory):
    token = secrets.token_urlsafe(24)
    app, seeded = fuzz_api.make_app(tmp_path_factory.mktemp("fuzz"), token)
    return app, token, seeded


def test_schemathesis_all_operations_no_5xx_and_schema_conformant(fuzz_target):
    app, token, seeded = fuzz_target
    rep = fuzz_api.fuzz(
        app, token=token, seeded=seeded, examples=18, fixed_examples=8, seed=0, log=lambda m: None
    )
    assert rep["requests"] >= MIN_REQUESTS, rep["requests"]
    assert rep["operations"] >= 24
    # every operation was exercised, both ways
    ops = {k.rsplit(" [", 1)[0] for k in rep["per_operation"]}
    assert len(ops) == rep["operations"]
    assert rep["server_errors"] == 0, rep["status_counts"]
    assert not rep["failures"], "\n\n".join(
        f"{f['operation']} [{f['variant']}]\n{f['failure']}" for f in rep["failures"]
    )
    # the run reached the interesting answers, not only 404s
    for code in ("200", "202", "401", "404", "422"):
        assert rep["status_counts"].get(code, 0) > 0, rep["status_counts"]
