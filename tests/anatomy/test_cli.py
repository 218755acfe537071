"""``swabsim anatomy list|show|build|import|remove`` and ``swabsim clearance``: JSON out, exit 2 on bad input."""

from __future__ import annotations

import json

import pytest
from swabsim.cli import main

from .conftest import METADATA_KEYS

MM = 1e-3


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_list_and_show(capsys):
    rc, out, _ = run(capsys, "anatomy", "list", "--json")
    assert rc == 0
    rows = {r["name"]: r for r in json.loads(out)["anatomies"]}
    assert rows["phantom"]["kind"] == "phantom" and rows["phantom"]["has_mesh"]
    assert rows["bent_tube"]["kind"] == "analytic"
    rc, out, _ = run(capsys, "anatomy", "show", "phantom", "--json")
    meta = json.loads(out)
    assert rc == 0 and meta["units"] == "m" and meta["fields"] == ["grid", "exact"]
    assert set(METADATA_KEYS) <= set(meta)


def test_unknown_anatomy_exits_2(capsys):
    rc, _, err = run(capsys, "anatomy", "show", "nosuch")
    assert rc == 2 and "anatomy: unknown anatomy 'nosuch'" in err and len(err.strip().splitlines()) == 1


def test_build_list_remove(capsys):
    rc, out, _ = run(
        capsys,
        "anatomy",
        "build",
        "--params",
        '{"septal_deviation": 0.002}',
        "--name",
        "cli_dev",
        "--no-fields",
        "--json",
    )
    assert rc == 0 and json.loads(out)["metadata"]["params"]["septal_deviation"] == 0.002
    rc, out, _ = run(capsys, "anatomy", "list", "--json")
    assert "cli_dev" in {r["name"] for r in json.loads(out)["anatomies"]}
    rc, _, err = run(capsys, "anatomy", "build", "--params", "{}", "--name", "cli_dev", "--no-fields")
    assert rc == 2 and "name:" in err and "already exists" in err
    assert run(capsys, "anatomy", "remove", "cli_dev")[0] == 0
    rc, out, _ = run(capsys, "anatomy", "list", "--json")
    assert "cli_dev" not in {r["name"] for r in json.loads(out)["anatomies"]}


@pytest.mark.parametrize(
    "params, field",
    [
        ('{"septal_deviation": 0.05}', "septal_deviation"),
        ('{"choana_x": 0.063}', "choana_x"),
        ("{not json", "params"),
        ("[1, 2]", "params"),
    ],
)
def test_build_refuses_bad_params_naming_the_field(capsys, params, field):
    rc, _, err = run(capsys, "anatomy", "build", "--params", params, "--name", "never")
    assert rc == 2 and err.startswith(f"swabsim anatomy: {field}") and len(err.strip().splitlines()) == 1


def test_import_and_refusals(capsys, tmp_path, airway):
    import trimesh

    path = tmp_path / "airway_mm.stl"
    trimesh.Trimesh(airway[0] * 1000, airway[1], process=False).export(path)
    rc, out, _ = run(
        capsys, "anatomy", "import", str(path), "--name", "cli_imp", "--units", "mm", "--no-fields", "--json"
    )
    assert rc == 0
    res = json.loads(out)
    assert res["metadata"]["kind"] == "imported" and res["metadata"]["source"]["units"] == "mm"
    rc, _, err = run(capsys, "anatomy", "import", str(tmp_path / "missing.stl"), "--name", "x1")
    assert rc == 2 and "file:" in err
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    rc, _, err = run(capsys, "anatomy", "import", str(empty), "--name", "x2")
    assert rc == 2 and "is empty" in err
    rc, _, err = run(capsys, "anatomy", "import", str(path), "--name", "x3", "--voxel-mm", "5")
    assert rc == 2 and "voxel-mm" in err


def test_clearance_command(capsys):
    rc, out, _ = run(
        capsys,
        "clearance",
        "--anatomy",
        "phantom",
        "--start",
        "0,-0.002,-0.003",
        "--end",
        "0.0949,-0.002,-0.003",
        "--json",
    )
    assert rc == 0
    res = json.loads(out)
    # the query's speed is the bench row clearance_query_ms, not an assert (machines differ)
    assert res["feasible"] and res["clearance_m"] > 0 and res["time_ms"] >= 0
    rc, out, _ = run(capsys, "clearance", "--start", "0,0,0", "--end", "0.075,0,0.045")
    assert rc == 0 and out.startswith("collides")
    for bad, field in (
        (("--start", "0,0"), "start"),
        (("--start", "0,0,x"), "start"),
        (("--start", "0,0,0", "--radius", "-1"), "radius"),
    ):
        rc, _, err = run(capsys, "clearance", "--end", "0.09,0,0", *bad)
        assert rc == 2 and err.startswith(f"swabsim clearance: {field}")
    rc, _, err = run(capsys, "clearance", "--anatomy", "nosuch", "--start", "0,0,0", "--end", "0.09,0,0")
    assert rc == 2 and "unknown anatomy" in err
