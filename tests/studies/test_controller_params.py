"""The controller's parameters on the job-kind table: defined once (defaults equal to the engine's
Controller), reaching every engine call of every kind that simulates, recorded in every summary, and
refused with the field's name when bad (CLI exit 2)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from swabsim.cli import main
from swabsim.physics.controllers import Controller
from swabsim.studies import kinds
from swabsim.studies.params import CONTROLLER_FIELDS, PARAMETERS, SimOptions
from swabsim.studies.runner import run_job
from swabsim.studies.simulate_job import controller_params

from .conftest import CENTER, FAST
from .test_params import SMALL

#: a controller away from every default
VELOCITY = {
    "controller": "velocity",
    "speed": 0.08,
    "ramp_time": 0.02,
    "force_limit": 0.3,
    "abort_force": 0.9,
    "detect_rise": 0.02,
    "detect_window": 0.03,
    "dwell": 0.1,
}


def test_defaults_are_the_engines():
    """One definition per parameter (PARAMETERS, SimOptions) and its default is the engine's."""
    engine = Controller()
    opts = SimOptions()
    for name in CONTROLLER_FIELDS:
        assert name in PARAMETERS and name in SimOptions.model_fields
        attr = "kind" if name == "controller" else name
        assert getattr(opts, name) == PARAMETERS[name].default == getattr(engine, attr), name
    assert controller_params(opts) == engine
    assert PARAMETERS["speed"].unit == "m/s" and PARAMETERS["abort_force"].unit == "N"


@pytest.mark.parametrize("kind", sorted(SMALL))
def test_every_engine_call_gets_the_runs_controller(kind, monkeypatch):
    """Spy on the engine: every simulate/simulate_batch call of every kind receives the run's
    controller, and the summary records it."""
    from swabsim import physics

    calls = []
    real_batch, real_single = physics.simulate_batch, physics.simulate

    def spy_batch(*a, **kw):
        calls.append(kw["controller"])
        return real_batch(*a, **kw)

    def spy_single(*a, **kw):
        calls.append(kw["controller"])
        return real_single(*a, **kw)

    monkeypatch.setattr(physics, "simulate_batch", spy_batch)
    monkeypatch.setattr(physics, "simulate", spy_single)
    compare = kind == "compare-controllers"  # runs its list of controllers with the run's settings
    body = {**SMALL[kind], **VELOCITY}
    if compare:
        del body["controller"]
    out = run_job(kind, body)
    assert calls, "no engine call seen"
    want = Controller(
        kind="velocity", speed=0.08, ramp_time=0.02, force_limit=0.3, abort_force=0.9, detect_rise=0.02,
        detect_window=0.03, dwell=0.1,
    )  # fmt: skip
    if compare:
        assert {c.kind for c in calls} == {"constant-force", "velocity", "admittance"}
        assert all(c == replace(want, kind=c.kind) for c in calls)
    else:
        assert all(c == want for c in calls)
    rec = out.summary["controller"]
    assert (
        rec["kind"] == (None if compare else "velocity")
        and rec["speed"] == 0.08
        and rec["abort_force"] == 0.9
    )
    kinds.get(kind).summary.model_validate(out.summary)


def test_default_summary_records_the_constant_force():
    out = run_job("simulate", {**FAST, **CENTER, "force": 0.08})
    s = out.summary
    assert s["controller"]["kind"] == "constant-force" and s["controller"]["abort_force"] is None
    assert not s["aborted"] and s["abort_time_s"] is None and s["max_grasp_force_N"] > 0
    assert len(out.arrays["trace_force_depth"]) == len(out.arrays["trace_t"])


def test_admittance_runs_and_records_its_gains():
    out = run_job(
        "simulate",
        {**FAST, **CENTER, "force": 0.3, "controller": "admittance", "admittance": [0.4, 8.0, 15.0]},
    )
    assert out.summary["controller"]["admittance"] == [0.4, 8.0, 15.0]
    assert json.loads(out.files["trace.json"])["commanded_velocity"][5] is not None


def _cli(capsys, *argv):
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


SIM = [
    "simulate",
    "--anatomy",
    "bent_tube",
    "--start",
    "0,0,0",
    "--end",
    "0.07968329839687371,0,0.010490505249950155",
]


@pytest.mark.parametrize(
    "flags, field, limit",
    [
        (["--speed", "0"], "speed", "gt=0"),
        (["--speed=-0.1"], "speed", "gt=0"),
        (["--force-limit", "0"], "force_limit", "gt=0"),
        (["--abort-force=-1"], "abort_force", "gt=0"),
        (["--admittance", "0.5,0,20"], "admittance.1", "gt=0"),
        (["--admittance", "0.5,10"], "admittance", "M,B,K"),
        (["--detect-window", "0"], "detect_window", "ge=0.001"),
        (["--dwell=-1"], "dwell", "ge=0"),
        (["--ramp-time", "11"], "ramp_time", "le=10"),
    ],
)
def test_cli_bad_controller_input_exits_2_naming_the_field(capsys, flags, field, limit):
    rc, out, err = _cli(capsys, *SIM, "--force", "0.05", *flags)
    assert rc == 2 and not out
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"swabsim simulate: {field}:") and limit in line, line


def test_cli_unknown_controller_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:  # argparse's choices
        main([*SIM, "--force", "0.05", "--controller", "pid"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--controller" in err and "velocity" in err


def test_cli_velocity_run(capsys):
    rc, out, err = _cli(
        capsys, *SIM, "--force", "0.2", "--nodes", "11", "--time-limit", "0.3", "--controller", "velocity",
        "--speed", "0.1", "--json",
    )  # fmt: skip
    assert rc == 0, err
    d = json.loads(out)
    assert d["controller"]["kind"] == "velocity" and d["controller"]["speed"] == 0.1
    for k in ("max_grasp_force_N", "aborted", "abort_time_s", "abort_reason", "arrival_detected_s"):
        assert k in d
