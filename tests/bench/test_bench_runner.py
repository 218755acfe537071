"""`swabsim bench`: the machine block (CPU model, SIMD level), progress per row, the former products."""

import json
import os

import numpy as np
import pytest
from swabsim import bench
from swabsim.bench import ROWS, row, run_benchmarks


@pytest.fixture
def fake_rows():
    """Two tiny rows: one that reports its progress, one that does not."""
    names = ["_test_progress_row", "_test_silent_row"]

    @row(names[0], "s", goal=1.0)
    def reporting(quick, progress=None):
        for i in range(4):
            progress((i + 1) / 4)
        return {"value": 0.5, "quick_seen": quick}

    @row(names[1], "s", goal=None)
    def silent(quick):
        return 2.0

    yield names
    for n in names:
        ROWS.pop(n, None)


def test_rows_report_progress_and_every_row_gets_start_and_end(fake_rows):
    seen = []
    rep = run_benchmarks(
        quick=True, only=fake_rows, progress=False, on_progress=lambda n, f: seen.append((n, f))
    )
    a, b = fake_rows
    assert [f for n, f in seen if n == a] == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]
    assert [f for n, f in seen if n == b] == [0.0, 1.0]
    res = {r["name"]: r for r in rep["results"]}
    assert res[a]["meets_goal"] is True and res[a]["quick_seen"] is True
    assert res[b]["value"] == 2.0 and res[b]["meets_goal"] is None


def test_machine_block_names_the_cpu_and_its_simd_level():
    m = bench._machine()
    assert isinstance(m["cpu_model"], str) and m["cpu_model"]
    assert m["simd"] in {"AVX512F", "AVX2", "AVX", "SSE4_2", "SSE2", "NEON", None}
    if os.path.exists("/proc/cpuinfo"):
        model, flags = bench._cpuinfo()
        if model:
            assert m["cpu_model"] == model
        if "avx512f" in flags:
            assert m["simd"] == "AVX512F"
        elif "avx2" in flags:
            assert m["simd"] == "AVX2"
    json.dumps(m)


def test_simd_level_from_cpuinfo_text():
    avx512 = "model name\t: Intel(R) Xeon(R) Gold 6248\nflags\t\t: fpu sse2 avx avx2 avx512f avx512bw\n"
    epyc = (
        "processor: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 sse4_2 avx fma avx2\n"
        "\nprocessor: 1\nflags: fpu\n"
    )
    arm = "processor: 0\nFeatures\t: fp asimd evtstrm\nHardware\t: BCM2835\n"
    for text, model, simd in (
        (avx512, "Intel(R) Xeon(R) Gold 6248", "AVX512F"),
        (epyc, "AMD EPYC", "AVX2"),
        (arm, "BCM2835", "NEON"),
    ):
        m, flags = bench._cpuinfo(text)
        assert m == model and bench.simd_level(flags) == simd
    assert bench.simd_level(set(), {"avx2", "sse2"}) == "AVX2"  # from LLVM's host features
    assert bench.simd_level(set()) is None


def test_cli_draws_a_bar_per_row_on_stderr_and_keeps_stdout_json(fake_rows, capsys):
    from swabsim.cli import main

    assert main(["bench", "--only", fake_rows[0], "--only", fake_rows[1], "--json"]) == 0
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert [r["name"] for r in rep["results"]] == fake_rows
    assert rep["machine"]["simd"] is not None or not os.path.exists("/proc/cpuinfo")
    assert fake_rows[0] in err and fake_rows[1] in err and "100%" in err
    assert main(["bench", "--only", fake_rows[1], "--json", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_former_products_agree_with_the_planes_product():
    """The bench's copy of the former free step (modes 0-2, for the before/after figures) computes
    the same product as the engine's, to rounding."""
    from swabsim.bench.core import legacy_free_step
    from swabsim.physics import engine
    from swabsim.physics._product import product

    eng = engine()
    Z = np.random.default_rng(2).standard_normal((11, 2 * eng.nq))
    alive = np.ones(11, bool)
    alive[4] = False
    ref = np.zeros_like(Z)
    product(Z, eng.product, alive, ref, eng.product_chunk)
    for mode in (0, 1, 2):
        out = np.zeros_like(Z)
        legacy_free_step(Z, eng.PhiT, alive, out, mode)
        assert np.all(out[4] == 0)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_profile_times_each_stage_and_restores_the_engine():
    """row_step_profile_us's stage timing wraps the engine's kernels for one run only: every stage of
    a run in contact takes time, together less than the run, and the engine's module is left as it was."""
    import importlib

    from swabsim.anatomy import get_anatomy
    from swabsim.bench.core import _profile
    from swabsim.physics import engine

    sim_mod = importlib.import_module("swabsim.physics.simulate")
    before = (sim_mod.step_pre, sim_mod.step_post, sim_mod.probe_mask)
    a = get_anatomy("bent_tube")
    rng = np.random.default_rng(5)
    s, e = a.nostril.sample(rng, 3), a.target_ellipse.sample(rng, 3)
    p = _profile(engine(), s, e, np.full(3, 0.1), a.field(), a.target(), 0.2)
    assert (sim_mod.step_pre, sim_mod.step_post, sim_mod.probe_mask) == before
    for k in ("first_half", "queries", "probe_mask", "contact_and_update"):
        assert p[k] > 0, k
    stages = p["first_half"] + p["queries"] + p["probe_mask"] + p["contact_and_update"]
    assert 0 < stages < p["total"] and p["row_steps"] >= 3 * 100
