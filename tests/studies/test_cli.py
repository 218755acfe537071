"""``swabsim optimize | sweep | perturb | spans``: JSON keys, output folders, input errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from swabsim.cli import main

from .conftest import SWEEP_BIN_KEYS

FAST_ARGS = ["--anatomy", "bent_tube", "--nodes", "11", "--time-limit", "1.5", "--no-progress"]


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_sweep_json_and_out_folder(capsys, tmp_path):
    rc, out, err = _run(
        capsys,
        "sweep",
        *FAST_ARGS,
        "--samples",
        "24",
        "--bins",
        "3",
        "--seed",
        "7",
        "--workers",
        "0",
        "--json",
        "--out",
        str(tmp_path),
    )
    assert rc == 0, err
    doc = json.loads(out)
    assert len(doc["bins"]) == 3 and sum(b["n"] for b in doc["bins"]) == 24
    for b in doc["bins"]:
        assert set(b) >= SWEEP_BIN_KEYS
    prov = doc["provenance"]
    assert prov["seed"] == 7 and prov["params"]["samples"] == 24 and prov["anatomy"] == "bent_tube"
    assert len(prov["anatomy_sha256"]) == 64 and prov["anatomy_hash_source"] == "metadata"
    assert prov["swabsim_version"]
    assert json.loads((tmp_path / "summary.json").read_text())["bins"] == doc["bins"]
    arrays = np.load(tmp_path / "arrays.npz")
    assert arrays["forces"].shape == (24,) and arrays["starts"].shape == (24, 3)
    assert (tmp_path / "figures" / "success_rate.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "figures" / "contact_force.png").exists()


def test_optimize_json_keys_then_perturb_and_spans_from_it(capsys, tmp_path):
    opt_dir = tmp_path / "opt"
    rc, out, err = _run(
        capsys,
        "optimize",
        *FAST_ARGS,
        "--force",
        "0.08",
        "--max-evaluations",
        "12",
        "--workers",
        "0",
        "--json",
        "--out",
        str(opt_dir),
    )
    assert rc == 0, err
    doc = json.loads(out)
    for key in (
        "reached",
        "objective",
        "mean_strain_energy_J",
        "start",
        "end",
        "pitch_deg",
        "yaw_deg",
        "offset_mm",
        "evaluations",
    ):
        assert key in doc
    assert doc["evaluations"] == len(np.load(opt_dir / "arrays.npz")["history_objective"])
    assert (opt_dir / "figures" / "history.png").exists()

    rc, out, err = _run(
        capsys,
        "perturb",
        *FAST_ARGS,
        "--center-from",
        str(opt_dir / "summary.json"),
        "--grid",
        "3",
        "--modes",
        "rotate_start",
        "--workers",
        "0",
        "--json",
    )
    assert rc == 0, err
    pdoc = json.loads(out)
    assert pdoc["center"]["start"] == pytest.approx(doc["start"])
    assert pdoc["modes"]["rotate_start"]["grid"] == [3, 3]

    rc, out, err = _run(
        capsys,
        "spans",
        *FAST_ARGS,
        "--samples",
        "16",
        "--thresholds",
        "0.2",
        "--optimized",
        str(opt_dir / "summary.json"),
        "--workers",
        "0",
        "--out",
        str(tmp_path / "spans"),
    )
    assert rc == 0, err
    assert "span_optimized" in out
    assert (tmp_path / "spans" / "files" / "spans.glb").exists()
    assert (tmp_path / "spans" / "figures" / "span_top.png").exists()


def test_clinical_start_pitch_yaw_as_initial_path(capsys):
    rc, out, err = _run(
        capsys,
        "optimize",
        *FAST_ARGS,
        "--start",
        "0,0,0",
        "--pitch",
        "7.5",
        "--yaw",
        "0",
        "--max-evaluations",
        "10",
        "--workers",
        "0",
        "--json",
    )
    assert rc == 0, err
    assert json.loads(out)["runs"][0]["x0"][:2] == pytest.approx([0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize(
    "argv,field",
    [
        (["sweep", "--samples", "0"], "samples"),
        (["sweep", "--force-min", "0.1", "--force-max", "0.05"], "force_max"),
        (["optimize", "--start", "1,2"], "start"),
        (["optimize", "--end", "0,0,0.08"], "--start"),
        (["optimize", "--starts", "1000"], "starts"),
        (["perturb", "--modes", "twist"], "modes"),
        (["spans", "--thresholds", "a,b"], "thresholds"),
        (["optimize", "--start", "0,0.01,0", "--end", "0.0797,0,0.0105", "--max-evaluations", "10"], "start"),
    ],
)
def test_bad_input_exits_2_naming_the_field(capsys, argv, field):
    rc, _out, err = _run(capsys, argv[0], *FAST_ARGS, "--workers", "0", *argv[1:])
    assert rc == 2
    assert field in err and len(err.strip().splitlines()) == 1


def test_sweep_on_a_local_cluster(capsys):
    rc, out, err = _run(
        capsys, "sweep", *FAST_ARGS, "--samples", "16", "--bins", "2", "--workers", "2", "--json"
    )
    assert rc == 0, err
    local = json.loads(out)
    rc, out, err = _run(
        capsys, "sweep", *FAST_ARGS, "--samples", "16", "--bins", "2", "--workers", "0", "--json"
    )
    assert [b["successes"] for b in json.loads(out)["bins"]] == [b["successes"] for b in local["bins"]]


def test_spans_from_a_sweep_folder_reuses_its_lines(capsys, tmp_path):
    rc, out, err = _run(
        capsys,
        "sweep",
        *FAST_ARGS,
        "--samples",
        "20",
        "--bins",
        "2",
        "--seed",
        "3",
        "--workers",
        "0",
        "--out",
        str(tmp_path / "sw"),
    )
    assert rc == 0, err
    arrays = np.load(tmp_path / "sw" / "arrays.npz")
    rc, out, err = _run(
        capsys,
        "spans",
        "--from-sweep",
        str(tmp_path / "sw"),
        "--thresholds",
        "0.1,0.2",
        "--json",
        "--no-progress",
    )
    assert rc == 0, err
    doc = json.loads(out)
    f, ok = arrays["forces"], arrays["reached"]
    assert [s["lines"] for s in doc["spans"]] == [int((ok & (f <= 0.1)).sum()), int((ok & (f <= 0.2)).sum())]
    assert doc["provenance"]["from_sweep"]["provenance"]["seed"] == 3
    assert doc["provenance"]["params"]["nodes"] == 11
    rc, out, err = _run(
        capsys, "spans", "--from-sweep", str(tmp_path / "sw"), "--nodes", "21", "--no-progress"
    )
    assert rc == 2 and "nodes" in err


def test_simulate_table_says_when_the_tip_starts_in_the_wall(capsys):
    """A start on the nostril ellipse's rim: the table gains one line with the overlap (the JSON has
    start_overlap_mm); a start at the centre of the phantom's nostril has none."""
    from swabsim.anatomy import get_anatomy

    a = get_anatomy("phantom")
    n = a.nostril
    c, ax, sa = np.asarray(n.center), np.asarray(n.axes), np.asarray(n.semi_axes)
    rim = c + 0.97 * sa[0] * ax[0]
    d, _ = a.field().query(rim[None])
    expect = max(1e-3 - float(d[0]), 0.0) * 1e3
    assert expect > 0.05  # the premise: a 1 mm tip there reaches into the wall
    end = ",".join(f"{x:.9g}" for x in a.target_ellipse.center)
    base = ["simulate", "--anatomy", "phantom", "--force", "0.05", "--time-limit", "0.02", f"--end={end}"]
    rc, out, _ = _run(capsys, *base, "--start=" + ",".join(f"{x:.9g}" for x in rim))
    assert rc == 0
    line = [x for x in out.splitlines() if x.startswith("start: the tip's sphere starts")]
    assert len(line) == 1 and f"{expect:.3f} mm inside tissue" in line[0]
    assert "escaped" in out and "max_compression_mm" in out
    rc, out, _ = _run(capsys, *base, "--start=" + ",".join(f"{x:.9g}" for x in c), "--json")
    assert rc == 0 and json.loads(out)["start_overlap_mm"] == 0.0


def test_simulate_remarks_name_an_escape_and_its_time():
    """The table's remark lines: an escape with its time and reason, nothing for a clean run."""
    from swabsim.cli.physics import _remarks

    esc = {"escaped": True, "escape_time_s": 0.1234, "escape_reason": "went through", "start_overlap_mm": 0.0}
    assert _remarks(esc) == ["ESCAPED at 0.123 s: went through"]
    assert _remarks({"escaped": False, "start_overlap_mm": 0.0}) == []
    (line,) = _remarks({"escaped": False, "stopped_stalled_s": 1.25})
    assert line.startswith("stalled: the stall stop ended the run at 1.250 s")
    assert _remarks({"escaped": False, "stopped_stalled_s": None}) == []


def test_simulate_stall_time_ends_a_wedged_line_and_says_so(capsys):
    """`swabsim simulate --stall-time 0.5` on a sweep line that wedges (line 5 of the seed-0 phantom
    sweep, 0.150 N): the JSON says when the stall stop ended it, the table says it in one line, and the
    objective is the penalty as without it; a negative stall time is refused naming the field."""
    from swabsim.anatomy import get_anatomy
    from swabsim.studies.sweep import sample_lines

    s, e, f = sample_lines(get_anatomy("phantom"), 4000, 0.001, 0.2, 0)
    base = [
        "simulate", "--anatomy", "phantom", "--force", f"{f[5]:.17g}", "--time-limit", "3",
        "--start=" + ",".join(f"{x:.17g}" for x in s[5]), "--end=" + ",".join(f"{x:.17g}" for x in e[5]),
    ]  # fmt: skip
    rc, out, _ = _run(capsys, *base, "--json")
    plain = json.loads(out)
    assert rc == 0 and plain["stopped_stalled_s"] is None and not plain["reached"]
    rc, out, _ = _run(capsys, *base, "--stall-time", "0.5", "--json")
    stalled = json.loads(out)
    assert rc == 0 and stalled["stopped_stalled_s"] is not None and 0.5 <= stalled["stopped_stalled_s"] < 3.0
    assert stalled["objective"] == plain["objective"] == 1000.0 and stalled["steps"] == plain["steps"]
    rc, out, _ = _run(capsys, *base, "--stall-time", "0.5")
    assert rc == 0 and any(x.startswith("stalled: the stall stop ended the run at") for x in out.splitlines())
    rc, _, err = _run(capsys, *base, "--stall-time", "-1")
    assert rc == 2 and "stall_time" in err and "ge=0" in err
