"""The job-kind table over REST: GET /api/v1/kinds, one route per kind, validation that honours
check_path, the force range at both ends, the tissue and swab fields, and the same result from the
CLI, REST and Python for each kind."""

from __future__ import annotations

import json

import pytest
from swabsim.cli import main
from swabsim.studies import kinds
from swabsim.studies.output import jsonable
from swabsim.studies.runner import run_job

from .utils.factories import simulate_body, target_center, wait_job

TIMING_KEYS = {"wall_time_s", "engine_time_s", "elapsed_s", "created_utc", "wall_s"}


def _center():
    return {"start": [0.0, 0.0, 0.0], "end": target_center("bent_tube")}


def small_bodies() -> dict[str, dict]:
    """Small, fast parameters of every kind that simulates (bent tube, 11 nodes, short runs)."""
    fast = {"anatomy": "bent_tube", "nodes": 11, "time_limit": 0.3, "friction": 0.3, "swab_radius": 0.9e-3}
    return {
        "simulate": {**fast, **_center(), "force": 0.06},
        "optimize": {**fast, "force": 0.06, "max_evaluations": 10},
        "sweep": {**fast, "samples": 3, "bins": 2, "seed": 5},
        "perturb": {**fast, "force": 0.06, "grid": 2, "modes": ["translate"], "center": _center()},
        "spans": {**fast, "samples": 3, "thresholds": [0.1], "seed": 5},
        "compare-controllers": {
            **fast,
            "samples": 2,
            "seed": 5,
            "controllers": ["constant-force", "velocity"],
        },
        "robust": {
            **{k: v for k, v in fast.items() if k != "anatomy"},
            "anatomies": "phantom",
            "force": 0.06,
            "max_evaluations": 3,
        },
    }


def _strip(doc):
    """A summary without its timings, as JSON would carry it."""
    doc = json.loads(json.dumps(jsonable(doc)))

    def walk(v):
        if isinstance(v, dict):
            return {k: walk(x) for k, x in v.items() if k not in TIMING_KEYS}
        if isinstance(v, list):
            return [walk(x) for x in v]
        return v

    return walk(doc)


def assert_close(a, b, rel: float = 1e-9, path: str = "summary") -> None:
    """Equal structure and values; floats to ``rel`` (the studies' tolerance across processes)."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), (path, set(a) ^ set(b) if isinstance(a, dict) else a)
        for k in b:
            assert_close(a[k], b[k], rel, f"{path}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, rel, f"{path}[{i}]")
    elif isinstance(b, float) and not isinstance(a, bool):
        assert a == pytest.approx(b, rel=rel, abs=1e-300), (path, a, b)
    else:
        assert a == b, (path, a, b)


def _argv(kind: str, body: dict) -> list[str]:
    """The CLI command for a kind's body (flags named after the fields)."""
    from swabsim.cli._kinds import flag_name

    argv = [kind]
    path_field = {"optimize": "initial", "perturb": "center"}.get(kind)
    for key, value in body.items():
        if key in ("start", "end") or key == path_field:
            spec = value if key == path_field else {key: value}
            for k2, v2 in spec.items():
                argv.append(f"--{k2}={','.join(map(repr, v2))}")  # "=": a value may start with "-"
        elif isinstance(value, bool):  # a switch: given when the value is not the default
            if value != kinds.get(kind).params.model_fields[key].default:
                argv.append(flag_name(key))
        elif isinstance(value, list):
            argv.append(f"{flag_name(key)}={','.join(map(str, value))}")
        else:
            argv.append(f"{flag_name(key)}={value}")
    if kind != "simulate":
        argv += ["--workers", "0", "--no-progress"]
    return argv + ["--json"]


def test_kinds_lists_every_kind_with_its_schema(api_sqlite):
    r = api_sqlite.get("/api/v1/kinds")
    assert r.status_code == 200
    doc = r.json()
    table = kinds.load()
    assert [k["name"] for k in doc["kinds"]] == list(table)
    assert {"simulate", "optimize", "sweep", "perturb", "spans"} <= set(table)
    openapi = api_sqlite.get("/openapi.json").json()["paths"]
    for k in doc["kinds"]:
        model = table[k["name"]].params
        assert set(k["params_schema"]["properties"]) == set(model.model_fields)
        assert k["summary_schema"]["type"] == "object"
        assert f"/api/v1/jobs/{k['name']}" in openapi  # one route per kind of the table
        if k["simulates"]:
            for f in ("tissue", "mucosa_modulus", "mucosa_thickness", "relaxation_time", "friction"):
                assert f in k["params_schema"]["properties"], (k["name"], f)
            assert k["defaults"]["time_limit"] == 7.0 and k["defaults"]["tissue"] == "paper"
            assert k["defaults"]["swab_radius"] == 1e-3 and k["defaults"]["dt"] == 1e-3
            assert k["limits"]["swab_radius"]["unit"] == "m"
            assert k["limits"]["tissue"]["choices"] == ["paper", "mucosa"]
    by = {k["name"]: k for k in doc["kinds"]}
    assert by["simulate"]["limits"]["force"] == {"ge": 0.001, "le": 1.0, "unit": "N"}
    assert by["simulate"]["interactive"] and not by["simulate"]["fan_out"]
    assert by["sweep"]["fan_out"] and by["optimize"]["path_fields"] == ["initial"]
    assert by["sweep"]["limits"]["force_min"]["ge"] == 0.001
    p = doc["parameters"]
    assert p["force"]["unit"] == "N" and (p["force"]["ge"], p["force"]["le"]) == (0.001, 1.0)
    assert p["time_limit"]["default"] == 7.0 and p["swab_radius"]["flag"] == "--swab-radius"
    assert p["mucosa_modulus"]["physics"] == "ContactParams.mucosa_modulus"
    assert api_sqlite.get("/api/v1/kinds/sweep").json()["name"] == "sweep"
    assert api_sqlite.get("/api/v1/kinds/teleport").status_code == 404
    # the kind filter of the job list takes every kind of the table (and import)
    for name in [*table, "import"]:
        assert api_sqlite.get("/api/v1/jobs", params={"kind": name}).status_code == 200
    assert api_sqlite.get("/api/v1/jobs", params={"kind": "teleport"}).status_code == 422


def test_check_path_false_runs_off_the_ellipse(api_sqlite, capsys):
    """A start 5 mm in front of the nostril plane: refused with check_path (the default), run without
    it, as the CLI's --no-path-check does, with the same result."""
    body = simulate_body(start=[-0.005, 0.0, 0.0], nodes=11, time_limit=0.3)
    r = api_sqlite.post("/api/v1/jobs/simulate", json=body)
    assert r.status_code == 422 and r.json()["message"].startswith("start:"), r.text
    r = api_sqlite.post("/api/v1/jobs/simulate", json={**body, "check_path": False})
    assert r.status_code == 202, r.text
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=120)
    assert job["state"] == "succeeded", job
    rest = api_sqlite.get(f"/api/v1/jobs/{job['id']}/result").json()
    assert rest["start"] == [-0.005, 0.0, 0.0] and rest["steps"] > 0
    rc = main(_argv("simulate", body)[:-1] + ["--no-path-check", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert_close(_strip(json.loads(out)), _strip(rest))


def test_force_range_both_ends_over_rest(api_sqlite):
    r = api_sqlite.post("/api/v1/jobs/simulate", json=simulate_body(force=0.001, time_limit=0.05, nodes=11))
    assert r.status_code == 202, r.text
    for bad, limit in ((0.0009, "ge=0.001"), (1.01, "le=1.0")):
        r = api_sqlite.post("/api/v1/jobs/simulate", json=simulate_body(force=bad))
        assert r.status_code == 422 and r.json()["message"].startswith("force:"), r.text
        assert limit in r.json()["message"]
    for kind, body, field in (
        ("sweep", {"anatomy": "bent_tube", "force_min": 0.0009}, "force_min"),
        ("optimize", {"anatomy": "bent_tube", "forces": [0.1, 1.01]}, "forces.1"),
        ("spans", {"anatomy": "bent_tube", "thresholds": [0.0005]}, "thresholds.0"),
    ):
        r = api_sqlite.post(f"/api/v1/jobs/{kind}", json=body)
        assert r.status_code == 422 and r.json()["message"].startswith(f"{field}:"), r.text
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 1  # only the good one was stored


@pytest.mark.parametrize(
    "kind,change,field,limit",
    [
        ("simulate", {"mucosa_modulus": 0}, "mucosa_modulus", "gt=0.0"),
        ("simulate", {"mucosa_modulus": -1e5}, "mucosa_modulus", "gt=0.0"),
        ("simulate", {"mucosa_thickness": 0.0}, "mucosa_thickness", "gt=0.0"),
        ("simulate", {"relaxation_time": 0}, "relaxation_time", "gt=0.0"),
        ("simulate", {"friction": -0.01}, "friction", "ge=0.0"),
        ("simulate", {"swab_modulus": 0}, "swab_modulus", "gt=0.0"),
        ("simulate", {"tissue": "jelly"}, "tissue", None),
        ("simulate", {"swab_radius": 0.003}, "swab_radius", "lt=0.0025"),  # the bent tube's nostril
        ("sweep", {"swab_radius": 0.003}, "swab_radius", "lt=0.0025"),
        ("optimize", {"relaxation_time": -1.0}, "relaxation_time", "gt=0.0"),
        ("spans", {"mucosa_thickness": -1e-3}, "mucosa_thickness", "gt=0.0"),
        ("perturb", {"swab_radius": 0.0}, "swab_radius", "gt=0.0"),
    ],
)
def test_bad_tissue_and_swab_refused(api_sqlite, kind, change, field, limit):
    body = simulate_body() if kind == "simulate" else {"anatomy": "bent_tube"}
    r = api_sqlite.post(f"/api/v1/jobs/{kind}", json={**body, **change})
    assert r.status_code == 422, r.text
    msg = r.json()["message"]
    assert msg.startswith(f"{field}:"), msg
    if limit:
        assert limit in msg, msg
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0  # nothing stored


def test_every_simulating_kind_has_small_parameters():
    simulating = {n for n, k in kinds.load().items() if k.simulates}
    assert simulating == set(small_bodies()), simulating ^ set(small_bodies())


@pytest.mark.parametrize("kind", sorted(small_bodies()))
def test_cli_rest_python_same_result(api_sqlite, capsys, kind):
    """The same parameters give the same summary (timings aside) from Python (run_job), the CLI
    (flags generated from the kind's model) and REST (a job on the worker pool)."""
    body = small_bodies()[kind]
    py = _strip(run_job(kind, body).summary)
    rc = main(_argv(kind, body))
    out, err = capsys.readouterr()
    assert rc == 0, err
    cli = _strip(json.loads(out))
    r = api_sqlite.post(f"/api/v1/jobs/{kind}", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=240)
    assert job["state"] == "succeeded", job
    rest_raw = api_sqlite.get(f"/api/v1/jobs/{job['id']}/result").json()
    rest = _strip(rest_raw)
    assert_close(cli, py)
    assert_close(rest, py)
    assert py["tissue"]["friction"] == 0.3 and py["swab"]["radius"] == 0.9e-3
    kinds.get(kind).summary.model_validate(rest_raw)  # the kind's summary model describes it
