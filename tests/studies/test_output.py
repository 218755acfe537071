"""Provenance and output folders; every kind is registered."""

from __future__ import annotations

import json
from typing import ClassVar

import numpy as np
from swabsim.anatomy import get_anatomy
from swabsim.studies import kinds
from swabsim.studies.kinds import JobOutput
from swabsim.studies.output import anatomy_hash, provenance, write_output
from swabsim.studies.params import SweepParams


def test_every_study_kind_is_registered():
    assert {"simulate", "optimize", "sweep", "perturb", "spans"} <= set(kinds.names())


def test_anatomy_hash_is_stable_and_prefers_the_mesh_hash():
    a = get_anatomy("bent_tube")
    h1, src = anatomy_hash(a)
    assert src == "metadata" and h1 == anatomy_hash(get_anatomy("bent_tube"))[0]
    assert anatomy_hash(get_anatomy("narrow_tube"))[0] != h1

    class Meshed:
        metadata: ClassVar[dict] = {"mesh_sha256": "ab" * 32}

    assert anatomy_hash(Meshed()) == ("ab" * 32, "mesh_sha256")


def test_provenance_records_seed_params_and_versions():
    import swabsim

    p = SweepParams(anatomy="bent_tube", seed=11, samples=5)
    prov = provenance("sweep", p, get_anatomy("bent_tube"))
    assert prov["seed"] == 11 and prov["params"]["samples"] == 5
    assert prov["swabsim_version"] == swabsim.__version__
    assert prov["field"] == "analytic"
    json.dumps(prov)  # JSON-able


def test_write_output_layout(tmp_path):
    out = JobOutput(
        summary={"x": float("nan"), "y": np.float64(2.0)},
        arrays={"a": np.arange(3)},
        figures={"fig": b"\x89PNG..."},
        files={"m.stl": b"solid"},
    )
    paths = write_output(out, tmp_path / "o")
    names = sorted(p.relative_to(tmp_path / "o").as_posix() for p in paths)
    assert names == ["arrays.npz", "figures/fig.png", "files/m.stl", "summary.json"]
    assert json.loads((tmp_path / "o" / "summary.json").read_text()) == {"x": None, "y": 2.0}
    assert np.load(tmp_path / "o" / "arrays.npz")["a"].tolist() == [0, 1, 2]


def test_a_worker_with_another_anatomy_version_is_refused():
    import pytest
    from swabsim.studies.parallel import anatomy_sha256, check_same_anatomy, engine_options

    opts = engine_options(SweepParams(anatomy="bent_tube"))
    check_same_anatomy(opts, [anatomy_sha256(opts)] * 3)
    with pytest.raises(RuntimeError, match="changed while the study ran"):
        check_same_anatomy(opts, [anatomy_sha256(opts), "0" * 64])
