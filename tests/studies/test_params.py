"""The parameters and the job-kind table: one definition per physical parameter (defaults equal to the
engine's, ranges enforced at both ends), the tissue and swab of a run reaching every engine call of
every kind, and the CLI's generated flags."""

from __future__ import annotations

import inspect
import json

import pytest
from pydantic import Field, ValidationError
from swabsim.cli import main
from swabsim.physics import ContactParams, SwabParams, simulate_batch
from swabsim.studies import kinds
from swabsim.studies.params import (
    DT,
    FRICTION,
    LENGTH,
    NODES,
    PARAMETERS,
    SWAB_MODULUS,
    SWAB_RADIUS,
    TIME_LIMIT,
    EngineOptions,
    OptimizeParams,
    PerturbParams,
    SimulateParams,
    SpansParams,
    SweepParams,
)
from swabsim.studies.params import FORCE as FORCE_Q
from swabsim.studies.runner import run_job
from swabsim.studies.simulate_job import run_record, simulation_setup

from .conftest import CENTER, FAST

#: a run's tissue and swab, away from every default
TISSUE = {
    "tissue": "paper",
    "friction": 0.4,
    "swab_radius": 0.9e-3,
    "swab_modulus": 2.5e9,
}
MUCOSA = {
    "tissue": "mucosa",
    "mucosa_modulus": 1.2e5,
    "mucosa_thickness": 2.0e-3,
    "relaxation_time": 0.5,
    "friction": 0.3,
    "swab_radius": 0.8e-3,
    "swab_modulus": 2.0e9,
}

#: small, fast parameters of every kind of the table that simulates
SMALL = {
    "simulate": {**FAST, **CENTER, "force": 0.08},
    "optimize": {**FAST, "force": 0.08, "max_evaluations": 10},
    "sweep": {**FAST, "samples": 3, "bins": 2, "time_limit": 0.3, "seed": 3},
    "perturb": {**FAST, "grid": 2, "modes": ["translate"], "time_limit": 0.3, "center": CENTER},
    "spans": {**FAST, "samples": 3, "thresholds": [0.1], "time_limit": 0.3, "seed": 3},
    "robust": {"anatomies": "phantom", "nodes": 11, "time_limit": 0.3, "force": 0.08, "evaluate_only": True},
    "compare-controllers": {**FAST, "samples": 2, "time_limit": 0.3, "seed": 3, "optimum": CENTER},
}


def test_defaults_are_the_engines():
    """The defaults of the parameter table are the engine's own (SwabParams, ContactParams,
    simulate_batch), so the CLI, the API and Python run what the engine would by default."""
    swab, contact = SwabParams(), ContactParams()
    sig = inspect.signature(simulate_batch).parameters
    assert SWAB_RADIUS.default == swab.radius
    assert SWAB_MODULUS.default == swab.youngs_modulus
    assert LENGTH.default == swab.length and NODES.default == swab.nodes
    assert DT.default == sig["dt"].default and TIME_LIMIT.default == sig["time_limit"].default == 7.0
    assert FRICTION.default is None  # null = the preset's, which is the engine's default
    assert ContactParams.preset("paper") == contact


def test_default_run_maps_to_the_unchanged_engine():
    """Default parameters give exactly the engine objects of before (the bitwise tests rely on it)."""
    opts = EngineOptions(anatomy="bent_tube")
    *_, swab, contact = simulation_setup(opts)
    assert swab == SwabParams(length=0.15, nodes=31)
    assert contact == ContactParams(scheme="implicit")


@pytest.mark.parametrize("values", [TISSUE, MUCOSA], ids=["paper", "mucosa"])
def test_simulation_setup_carries_tissue_and_swab(values):
    p = EngineOptions(anatomy="bent_tube", contact_scheme="explicit", **values)
    *_, swab, contact = simulation_setup(p)
    assert contact.law == values["tissue"] and contact.scheme == "explicit"
    assert contact.friction == values["friction"]
    for key in ("mucosa_modulus", "mucosa_thickness", "relaxation_time"):
        if key in values:
            assert getattr(contact, key) == values[key]
    assert swab.radius == values["swab_radius"] and swab.youngs_modulus == values["swab_modulus"]
    rec = run_record(p)
    assert rec["tissue"]["law"] == values["tissue"] and rec["tissue"]["friction"] == values["friction"]
    assert rec["swab"]["radius"] == values["swab_radius"]


def test_every_simulating_kind_is_covered():
    """A new kind that simulates must get small parameters here (and in the service tests)."""
    simulating = {n for n, k in kinds.load().items() if k.simulates}
    assert simulating == set(SMALL), simulating ^ set(SMALL)


@pytest.mark.parametrize("kind", sorted(SMALL))
def test_every_engine_call_gets_the_runs_tissue_and_swab(kind, monkeypatch):
    """Spy on the engine: every simulate/simulate_batch call of every kind (sweep, optimize, perturb,
    spans, parallel chunks) receives the run's ContactParams and SwabParams, and the summary records
    them."""
    from swabsim import physics

    calls = []
    real_batch, real_single = physics.simulate_batch, physics.simulate

    def spy_batch(*a, **kw):
        calls.append((kw["contact"], kw["swab"]))
        return real_batch(*a, **kw)

    def spy_single(*a, **kw):
        calls.append((kw["contact"], kw["swab"]))
        return real_single(*a, **kw)

    monkeypatch.setattr(physics, "simulate_batch", spy_batch)
    monkeypatch.setattr(physics, "simulate", spy_single)
    body = {**SMALL[kind], **TISSUE}
    out = run_job(kind, body)
    assert calls, "no engine call seen"
    for contact, swab in calls:
        assert contact.friction == 0.4 and contact.law == "paper"
        assert swab.radius == 0.9e-3 and swab.youngs_modulus == 2.5e9 and swab.nodes == 11
    assert out.summary["tissue"]["friction"] == 0.4 and out.summary["swab"]["radius"] == 0.9e-3
    kinds.get(kind).summary.model_validate(out.summary)  # the kind's summary model describes it


def test_perturb_without_centre_optimises_with_the_runs_tissue(monkeypatch):
    from swabsim import physics

    seen = []
    real = physics.simulate_batch

    def spy(*a, **kw):
        seen.append(kw["contact"].friction)
        return real(*a, **kw)

    monkeypatch.setattr(physics, "simulate_batch", spy)
    body = {**FAST, "grid": 2, "modes": ["translate"], "time_limit": 0.3, "friction": 0.35}
    run_job("perturb", body)
    assert len(seen) > 1 and set(seen) == {0.35}  # the optimisation first, then the grid


def test_mucosa_reaches_the_engine(monkeypatch):
    """A mucosa run reaches the engine with its values and records them."""
    from swabsim import physics

    seen = []
    real = physics.simulate

    def spy(*a, **kw):
        seen.append(kw["contact"])
        return real(*a, **kw)

    monkeypatch.setattr(physics, "simulate", spy)
    out = run_job("simulate", {**SMALL["simulate"], **MUCOSA})
    c = seen[0]
    assert (c.law, c.mucosa_modulus, c.mucosa_thickness, c.relaxation_time) == ("mucosa", 1.2e5, 2e-3, 0.5)
    t = out.summary["tissue"]
    assert (t["law"], t["mucosa_modulus"], t["mucosa_thickness"]) == ("mucosa", 1.2e5, 2e-3)
    assert out.summary["escaped"] is False


FORCE_FIELDS = [
    (SimulateParams, {**CENTER}, "force", lambda f: {"force": f}),
    (OptimizeParams, {}, "force", lambda f: {"force": f}),
    (OptimizeParams, {}, "forces.0", lambda f: {"forces": [f]}),
    (SweepParams, {"force_max": 1.0}, "force_min", lambda f: {"force_min": f}),
    (SweepParams, {"force_min": 0.001}, "force_max", lambda f: {"force_max": f}),
    (PerturbParams, {}, "force", lambda f: {"force": f}),
    (SpansParams, {"force_max": 1.0}, "thresholds.0", lambda f: {"thresholds": [f]}),
    (SpansParams, {"force_max": 1.0}, "force_min", lambda f: {"force_min": f}),
]


@pytest.mark.parametrize(
    "model,base,field,make", FORCE_FIELDS, ids=[f"{m.__name__}.{f}" for m, _, f, _ in FORCE_FIELDS]
)
def test_force_range_both_ends(model, base, field, make):
    """Every force is 0.001-1 N: 0.001 and 1 accepted, 0.0009 and 1.01 refused naming the field."""
    if field == "force_max":
        model.model_validate({**base, **make(1.0)})
    else:
        model.model_validate({**base, **make(0.001)})
    for bad, limit in ((0.0009, "greater than or equal to 0.001"), (1.01, "less than or equal to 1")):
        with pytest.raises(ValidationError) as err:
            model.model_validate({**base, **make(bad)})
        e = err.value.errors()[0]
        assert ".".join(map(str, e["loc"])) == field and limit in e["msg"], e


def _cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


SIM_ARGS = [
    "simulate",
    "--anatomy",
    "bent_tube",
    "--start",
    "0,0,0",
    "--end",
    ",".join(map(str, CENTER["end"])),
]


@pytest.mark.parametrize(
    "flags,field,limit",
    [
        (["--force", "0.0009"], "force", "ge=0.001"),
        (["--force", "1.01"], "force", "le=1.0"),
        (["--force", "0.05", "--mucosa-modulus", "0"], "mucosa_modulus", "gt=0.0"),
        (["--force", "0.05", "--mucosa-modulus=-5e4"], "mucosa_modulus", "gt=0.0"),
        (["--force", "0.05", "--mucosa-thickness", "0"], "mucosa_thickness", "gt=0.0"),
        (["--force", "0.05", "--relaxation-time", "0"], "relaxation_time", "gt=0.0"),
        (["--force", "0.05", "--friction=-0.1"], "friction", "ge=0.0"),
        (["--force", "0.05", "--swab-modulus", "0"], "swab_modulus", "gt=0.0"),
        (["--force", "0.05", "--swab-radius", "0.003"], "swab_radius", "lt=0.0025"),
    ],
)
def test_cli_bad_input_exits_2_naming_the_field(capsys, flags, field, limit):
    rc, out, err = _cli(capsys, *SIM_ARGS, *flags)
    assert rc == 2 and not out
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"swabsim simulate: {field}:") and limit in line, line


def test_cli_force_lower_end_runs(capsys):
    rc, out, err = _cli(
        capsys, *SIM_ARGS, "--force", "0.001", "--nodes", "11", "--time-limit", "0.05", "--json"
    )
    assert rc == 0, err
    assert json.loads(out)["steps"] == 50


def test_cli_study_swab_too_wide_before_any_cluster(capsys):
    rc, out, err = _cli(capsys, "sweep", "--anatomy", "bent_tube", "--swab-radius", "0.004", "--workers", "2")
    assert rc == 2 and not out and "swab_radius:" in err and "lt=0.0025" in err


def test_cli_flags_are_generated_from_the_models():
    """Every scalar field of every kind has its flag (named after it, or its contract name)."""
    from swabsim.cli import build_parser
    from swabsim.cli._kinds import flag_name

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, k in kinds.load().items():
        if name not in sub.choices:
            continue
        flags = {s for a in sub.choices[name]._actions for s in a.option_strings}
        for field in PARAMETERS:
            if field in k.params.model_fields:
                assert flag_name(field) in flags, (name, field)
    sim = {s for a in sub.choices["simulate"]._actions for s in a.option_strings}
    assert {"--tissue", "--mucosa-modulus", "--swab-radius", "--no-path-check", "--pitch", "--trace"} <= sim
    opt = {s for a in sub.choices["optimize"]._actions for s in a.option_strings}
    assert {"--forces", "--linear-objective", "--start", "--workers", "--seed", "--friction"} <= opt


def test_a_new_kind_is_picked_up_from_its_decorator(monkeypatch):
    """A kind registered with ``@kind`` in the existing style joins the table with inferred fields,
    its own check, a generated CLI command and a /kinds entry, and run_job records its tissue/swab."""
    from swabsim.cli import build_parser
    from swabsim.studies.params import SimOptions
    from swabsim.studies.runner import JobOutput

    class ToyParams(SimOptions):
        anatomies: list[str] = Field(default_factory=lambda: ["bent_tube"])
        force: float = FORCE_Q.field(0.2)

    def toy_check(kind_name, p):
        return ("anatomies", "anatomies: at least one") if not p.anatomies else None

    table = dict(kinds.load())
    monkeypatch.setattr(kinds, "_TABLE", table)

    @kinds.kind("toy", params=ToyParams, check=toy_check)  # (a module-level model is inferred)
    def run_toy(p: ToyParams, *, progress, cancelled, client=None) -> JobOutput:
        """A toy study over several anatomies."""
        return JobOutput(summary={"n": len(p.anatomies)})

    k = kinds.get("toy")
    assert k.params is ToyParams and k.simulates and k.fan_out and not k.interactive
    assert k.description == "A toy study over several anatomies." and k.path_fields == ()
    assert any(d["name"] == "toy" for d in kinds.describe()["kinds"])
    with pytest.raises(kinds.JobInputError) as err:
        kinds.check_job("toy", ToyParams(anatomies=[]))
    assert err.value.loc == ("anatomies",)
    out = run_job("toy", {"friction": 0.5})
    assert out.summary["n"] == 1 and out.summary["tissue"]["friction"] == 0.5
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    flags = {s for a in sub.choices["toy"]._actions for s in a.option_strings}
    assert {"--force", "--friction", "--swab-radius", "--workers", "--json"} <= flags
