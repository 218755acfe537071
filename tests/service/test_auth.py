"""With SWABSIM_API_TOKEN set, every mutating route refuses a request without the right token;
reads stay open; tokens are compared in constant time and never logged."""

from __future__ import annotations

import logging
import re
import secrets

import pytest
from fastapi.routing import iter_route_contexts
from swabsim.service.core.config import load_config
from swabsim.settings import Settings

from .conftest import app_client, make_config
from .utils.factories import simulate_body

MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
TOKEN = secrets.token_urlsafe(24)


@pytest.fixture
def api_token(cluster, tmp_path):
    with app_client(make_config(tmp_path, api_token=TOKEN), cluster.scheduler_address) as c:
        yield c


def _routes(app):
    out = []
    for rc in iter_route_contexts(app.routes):
        methods = set(getattr(rc, "methods", None) or ())
        out.append((rc.path, methods))
    return out


def _fill(path: str) -> str:
    return re.sub(
        r"\{[^}]+\}",
        lambda m: (
            "bent_tube"
            if m.group(0) == "{name}"
            else "simulate"
            if m.group(0) == "{kind}"
            else "0123456789abcdef0123456789abcdef"
        ),
        path,
    )


def test_every_mutating_route_needs_the_token(api_token, caplog):
    app = api_token.app
    mutating = [(p, m) for p, ms in _routes(app) for m in ms & MUTATING]
    paths = {p for p, _ in mutating}
    # the routes this test must cover are really there (a refactor that drops them fails here)
    for expected in (
        "/api/v1/jobs/simulate",
        "/api/v1/jobs/sweep",
        "/api/v1/jobs/{job_id}/cancel",
        "/api/v1/anatomies/{name}/pick",
        "/api/v1/paths/resolve",
        "/api/v1/anatomies",
    ):
        assert expected in paths
    caplog.set_level(logging.DEBUG)
    for path, method in mutating:
        url = _fill(path)
        for headers in (
            {},
            {"Authorization": "Bearer wrong-token-of-some-length"},
            {"Authorization": TOKEN},
            {"Authorization": f"Basic {TOKEN}"},
        ):
            r = api_token.request(method, url, json={}, headers=headers)
            assert r.status_code == 401, (method, url, headers, r.status_code, r.text)
            assert r.headers["www-authenticate"] == "Bearer"
        # with the token the request gets past the check; an unknown field keeps it from queueing a job
        # (an optimisation with every default, left running on the session's worker, slowed later tests)
        body = {"not_a_field": 0}
        r = api_token.request(method, url, json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code != 401, (method, url)
        assert r.status_code != 202, (method, url, r.text)
    r = api_token.post(
        "/api/v1/jobs/simulate",
        json=simulate_body(time_limit=0.05),
        headers={"Authorization": f"Bearer {TOKEN}"},
    )
    assert r.status_code == 202
    assert "job queued" in caplog.text  # the capture works ...
    assert TOKEN not in caplog.text  # ... and the token is in no record


def test_reads_are_open_and_a_good_token_works(api_token):
    assert api_token.get("/api/v1/jobs").status_code == 200
    assert api_token.get("/api/v1/anatomies").status_code == 200
    assert api_token.get("/health").status_code == 200
    r = api_token.post(
        "/api/v1/jobs/simulate",
        json=simulate_body(time_limit=0.05),
        headers={"Authorization": f"Bearer {TOKEN}"},
    )
    assert r.status_code == 202
    assert TOKEN not in api_token.get(f"/api/v1/jobs/{r.json()['id']}").text


def test_token_comparison_is_constant_time():
    import inspect

    from swabsim.service.api import deps

    src = inspect.getsource(deps.check_token)
    assert "hmac.compare_digest" in src and "==" not in src.replace("!=", "")


@pytest.mark.parametrize("bad", ["changethis", "changeme", "short"])
def test_placeholder_tokens_are_refused(bad):
    with pytest.raises(ValueError, match="SWABSIM_API_TOKEN"):
        load_config(Settings(api_token=bad))


def test_log_filter_redacts_the_token(capsys):
    from swabsim.service.core.logging import configure_logging, job_context

    configure_logging("INFO", json_lines=True, secrets=[TOKEN])
    try:
        with job_context("abc123"):
            logging.getLogger("swabsim.test").warning("header was Bearer %s", TOKEN)
        err = capsys.readouterr().err
        assert TOKEN not in err and "***" in err and '"job_id":"abc123"' in err
    finally:
        for h in list(logging.getLogger().handlers):
            logging.getLogger().removeHandler(h)
