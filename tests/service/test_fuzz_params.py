"""Property-based: any JSON body posted to any job kind is either queued (202) or refused with a 422
that names a field; never a server error. The app has no reachable scheduler, so nothing runs."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from swabsim.studies import kinds

from .conftest import make_config
from .utils.factories import simulate_body

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(
        [0.0, 0.05, 1.0, -1.0, 1e-4, 60.0, 61.0, 100_000, 100_001, "bent_tube", "halfspace", "phantom"]
    ),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=4),
    st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),
    st.dictionaries(st.text(max_size=8), scalars, max_size=3),
)


@pytest.fixture(scope="module")
def offline_api(tmp_path_factory):
    from fastapi.testclient import TestClient
    from swabsim.service.main import create_app

    app = create_app(make_config(tmp_path_factory.mktemp("fuzz")), scheduler="tcp://127.0.0.1:9")
    with TestClient(app) as c:
        yield c


@pytest.mark.parametrize("kind", sorted(kinds.names()))
def test_any_body_is_queued_or_refused_with_422(offline_api, kind):
    fields = sorted(kinds.get(kind).params.model_fields)
    base = simulate_body() if kind == "simulate" else {"anatomy": "bent_tube"}

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(st.dictionaries(st.sampled_from(fields + ["bogus"]), values, max_size=4), st.booleans())
    def check(change, keep_base):
        body = {**base, **change} if keep_base else change
        r = offline_api.post(
            f"/api/v1/jobs/{kind}",
            content=json.dumps(body, allow_nan=True),
            headers={"Content-Type": "application/json"},
        )
        assert r.status_code in (202, 422), (body, r.status_code, r.text)
        out = r.json()
        if r.status_code == 422:
            assert out["message"] and ":" in out["message"], out
        else:
            kinds.get(kind).params.model_validate(out["params"])  # what was stored is valid

    check()
