"""``swabsim.client.Client`` and the ``swabsim submit/jobs/result`` commands against a live uvicorn
server on a loopback port."""

from __future__ import annotations

import json
import secrets
import threading
import time

import numpy as np
import pytest
from swabsim.client import ApiError, Client

from .conftest import make_config
from .utils.factories import free_port, long_simulate_body, simulate_body

TOKEN = secrets.token_urlsafe(24)


@pytest.fixture(scope="module")
def live_server(cluster, tmp_path_factory):
    import uvicorn
    from swabsim.service.main import create_app

    app = create_app(
        make_config(tmp_path_factory.mktemp("live"), api_token=TOKEN), scheduler=cluster.scheduler_address
    )
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, access_log=False)
    )
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    url = f"http://127.0.0.1:{port}"
    t_end = time.monotonic() + 60
    while not (server.started and app.state.swabsim.executor.wait_connected(0.1)):
        assert time.monotonic() < t_end, "server did not start"
        time.sleep(0.05)
    yield url
    server.should_exit = True
    th.join(30)


def test_client_round_trip(live_server):
    with Client(live_server, token=TOKEN) as c:
        assert c.health() == {"status": "ok"} and c.ready()["workers"] == 1
        assert TOKEN not in repr(c)
        seen = []
        jid = c.submit("simulate", **simulate_body(time_limit=0.3))
        job = c.wait(jid, progress=lambda f, m: seen.append((f, m)), timeout=90)
        assert job["state"] == "succeeded"
        assert seen[-1][0] == 1.0 and all(0.0 <= f <= 1.0 for f, _ in seen)
        assert [f for f, _ in seen] == sorted(f for f, _ in seen)
        assert c.get(jid)["id"] == jid
        summary = c.result(jid)
        assert summary["steps"] > 0 and "reached" in summary
        arrays = c.arrays(jid)
        trace = c.trace(jid)
        np.testing.assert_allclose(arrays["trace_t"], trace["t"])
        assert (
            c.file(jid, "trace.json") == json.dumps(trace).encode()
            or json.loads(c.file(jid, "trace.json")) == trace
        )
        assert any(a["name"] == "bent_tube" for a in c.anatomies())
        assert c.anatomy("bent_tube")["name"] == "bent_tube"
        assert c.pick("bent_tube", (-0.01, 0, 0), (1, 0, 0), "nostril")["inside"] is True
        resolved = c.resolve_path("bent_tube", (0, 0, 0), end=simulate_body()["end"])
        assert c.resolve_path(
            "bent_tube", (0, 0, 0), pitch_deg=resolved["pitch_deg"], yaw_deg=resolved["yaw_deg"]
        )["end"] == pytest.approx(simulate_body()["end"], abs=1e-9)
        assert jid in [j["id"] for j in c.jobs(state="succeeded")["items"]]

        with pytest.raises(ApiError) as err:
            c.submit("simulate", **simulate_body(force=7.0))
        assert err.value.status == 422 and err.value.message.startswith("force:")
        with pytest.raises(ApiError) as err:
            c.figure(jid, "nothing")
        assert err.value.status == 404
        with pytest.raises(ApiError) as err:
            c.upload_anatomy(b"", name="empty_upload")
        assert err.value.status == 422 and "empty" in err.value.message
        clear = c.clearance("bent_tube", (0, 0, 0), simulate_body()["end"])
        assert "clearance_m" in clear

        long_id = c.submit("simulate", **long_simulate_body(30.0))
        t_end = time.monotonic() + 60
        while c.get(long_id)["state"] != "running":
            assert time.monotonic() < t_end
            time.sleep(0.05)
        c.cancel(long_id)
        assert c.wait(long_id, timeout=20)["state"] == "cancelled"


def test_client_without_token_is_refused(live_server):
    with Client(live_server) as c:
        with pytest.raises(ApiError) as err:
            c.submit("simulate", **simulate_body())
        assert err.value.status == 401
        assert c.jobs()["total"] >= 0  # reads need no token


def test_wait_with_tqdm(live_server):
    from tqdm import tqdm

    with (
        Client(live_server, token=TOKEN) as c,
        tqdm(total=1.0, disable=False, file=open("/dev/null", "w")) as bar,
    ):
        jid = c.submit("simulate", **simulate_body(time_limit=0.2))
        assert c.wait(jid, progress=bar, timeout=60)["state"] == "succeeded"
        assert bar.n == 1.0


def test_cli_against_live_server(live_server, monkeypatch, capsys):
    from swabsim.cli import main

    monkeypatch.setenv("SWABSIM_API_URL", live_server)
    monkeypatch.setenv("SWABSIM_API_TOKEN", TOKEN)
    body = simulate_body(time_limit=0.2)
    end = ",".join(str(x) for x in body["end"])
    assert (
        main(
            [
                "submit",
                "simulate",
                "--json-body",
                json.dumps({"anatomy": "bent_tube"}),
                "--start",
                "0,0,0",
                "--end",
                end,
                "--force",
                "0.05",
                "--time-limit",
                "0.2",
                "--wait",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] > 0 and out["force_N"] == 0.05
    assert main(["submit", "simulate", "--json-body", json.dumps(body)]) == 0
    jid = capsys.readouterr().out.strip()
    assert len(jid) == 32
    with Client(live_server) as c:
        c.wait(jid, timeout=60)
    assert main(["jobs", "--state", "succeeded", "--json"]) == 0
    assert jid in [j["id"] for j in json.loads(capsys.readouterr().out)["items"]]
    assert main(["jobs"]) == 0
    assert jid in capsys.readouterr().out
    assert main(["result", jid, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] > 0
    assert main(["submit", "simulate", "--json-body", json.dumps({**body, "force": 9})]) == 2
    assert "force:" in capsys.readouterr().err
    assert main(["result", "0123456789abcdef0123456789abcdef"]) == 2
    monkeypatch.setenv("SWABSIM_API_URL", "http://127.0.0.1:9")
    assert main(["jobs"]) == 2
    assert "cannot reach the API" in capsys.readouterr().err
