"""Service bugs found by the reliability tests, each with the test that found it in small."""

from __future__ import annotations

import secrets

import pytest

TOKEN = secrets.token_urlsafe(24)


@pytest.fixture(scope="module")
def offline_app(tmp_path_factory):
    """The app with a token and no reachable scheduler (nothing runs)."""
    from fastapi.testclient import TestClient

    from swabsim.service.core.config import load_config
    from swabsim.service.main import create_app
    from swabsim.settings import Settings

    data = tmp_path_factory.mktemp("regressions") / "data"
    cfg = load_config(
        Settings(data_dir=data), database_url=f"sqlite:///{data / 'swabsim.db'}", dask_scheduler=None, api_token=TOKEN
    )
    with TestClient(create_app(cfg, scheduler="tcp://127.0.0.1:9")) as c:
        yield c


def test_undecodable_json_body_is_a_422_with_a_message(offline_app):
    """Found by the fuzzer (test_api_fuzz): a JSON body that is not UTF-8 got FastAPI's undocumented
    400 "There was an error parsing the body"; it is now the documented 422 whose message names the
    body."""
    c = offline_app
    for path in ("/api/v1/jobs/simulate", "/api/v1/paths/resolve", "/api/v1/anatomies/bent_tube/pick"):
        r = c.post(
            path,
            content=b"\xff\xfe{",
            headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"},
        )
        assert r.status_code == 422, (path, r.status_code, r.text)
        assert r.json()["message"].startswith("body: not valid JSON"), r.json()
        assert r.json()["detail"][0]["type"] == "json_invalid"
    # other HTTP errors keep their status and headers (FastAPI reads the body before it runs the
    # token check, so an unreadable body is refused with 422 even without a token)
    r = c.post("/api/v1/jobs/simulate", json={}, headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert c.get("/api/v1/jobs/0123").status_code == 404
