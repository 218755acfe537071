"""The free step's product (physics/_product.py): planes of Phi, bitwise batch independence, no FMA."""

import platform

import numpy as np
import pytest
from swabsim.physics import SwabParams, _product
from swabsim.physics.integrator import propagator


@pytest.fixture(scope="module")
def phi():
    return propagator(SwabParams(), 1e-3).Phi


@pytest.fixture(scope="module")
def pl(phi):
    return _product.planes(phi)


def _states(rng, n, size=302):
    """States over many decades, with exact zeros and subnormals among them."""
    z = rng.standard_normal((n, size)) * 10.0 ** rng.uniform(-12, 3, (n, size))
    z[rng.random((n, size)) < 0.05] = 0.0
    z[rng.random((n, size)) < 0.01] = 1e-310
    return z


def test_planes_of_phi_decouple_exactly_and_v_equals_w(phi, pl):
    """In beam.py's DOF order the axial, v and w planes do not couple: every off-plane entry of Phi is
    exactly 0; the v and w blocks agree to rounding (1.4e-11 of a row's 1-norm, measured)."""
    ax, bv, bw = _product.plane_indices(151)
    assert sorted(np.concatenate([ax, bv, bw]).tolist()) == list(range(302))
    assert (len(ax), len(bv), len(bw)) == (62, 120, 120)
    for g in (ax, bv, bw):
        for h in (ax, bv, bw):
            if g is not h:
                assert np.count_nonzero(phi[np.ix_(g, h)]) == 0
    Bv, Bw = phi[np.ix_(bv, bv)], phi[np.ix_(bw, bw)]
    rel = np.abs(Bv - Bw).max(axis=1) / np.abs(Bv).sum(axis=1)
    assert 0 < rel.max() < 1e-10
    assert len(pl.bv) == 120  # the structured form, not the dense fallback
    assert _product.macs(pl) == (62**2 + 2 * 120**2, 302**2)  # 32,644 vs 91,204: 64 % fewer


def test_product_is_the_sequential_dense_sum(phi, pl):
    """Bit for bit the plain term-by-term sum with Phi (its v and w blocks set to their mean), and
    within rounding of BLAS's product with that matrix."""
    nb = len(pl.bv)
    ref_phi = phi.copy()
    for g in (pl.bv, pl.bw):
        ref_phi[np.ix_(g, g)] = pl.Bm[:nb, :nb]
    z = _states(np.random.default_rng(4), 12)
    out = np.zeros_like(z)
    _product.product(z, pl, np.ones(len(z), bool), out, _product.CHUNK_ROWS)
    for b in range(len(z)):
        assert np.array_equal(out[b], _product.dense_sequential(ref_phi, z[b]))
    blas = z @ ref_phi.T
    scale = (np.abs(ref_phi) @ np.abs(z.T)).T
    assert np.all(np.abs(out - blas) <= 1e-13 * scale)


def test_every_batch_size_and_position_gives_a_row_the_same_bits(pl):
    """Random states in batches of 1..300 rows at every position (some rows dead), through every
    chunking: each alive row equals the single-row call bitwise; dead rows are not written."""
    rng = np.random.default_rng(0)
    pool = _states(rng, 300)
    single = np.zeros_like(pool)
    for i in range(len(pool)):
        _product.product(pool[i : i + 1], pl, np.ones(1, bool), single[i : i + 1], _product.CHUNK_ROWS)
    assert np.all(np.isfinite(single))
    seen = np.zeros(len(pool), np.int64)
    for B in range(1, 301):
        pick = rng.permutation(len(pool))[:B] if B < 300 else rng.permutation(300)
        Z = pool[pick]
        alive = rng.random(B) < 0.9
        out = np.full_like(Z, np.nan)
        chunk = (_product.CHUNK_ROWS, 1, 7)[B % 3]
        _product.product(Z, pl, alive, out, chunk)
        assert np.array_equal(out[alive], single[pick[alive]]), B
        assert np.all(np.isnan(out[~alive]))
        seen[pick[alive]] += 1
    assert seen.min() > 0


def test_dense_fallback_where_planes_couple():
    """A propagator whose planes couple gets one dense block: the same fixed-order sums."""
    rng = np.random.default_rng(1)
    phi = rng.standard_normal((302, 302))
    pl = _product.planes(phi)
    assert len(pl.bv) == 0 and len(pl.ax) == 302
    z = _states(rng, 20)
    out = np.zeros_like(z)
    _product.product(z, pl, np.ones(20, bool), out, 3)
    for b in (0, 9, 19):
        assert np.array_equal(out[b], _product.dense_sequential(phi, z[b]))
        one = np.zeros((1, 302))
        _product.product(z[b : b + 1], pl, np.ones(1, bool), one, 3)
        assert np.array_equal(one[0], out[b])


_ASM_PROBE = """
import json, numpy as np
from swabsim.physics import SwabParams, _product
from swabsim.physics.integrator import propagator
pl = _product.planes(propagator(SwabParams(), 1e-3).Phi)
z = np.ones((40, 302))
for B in (40, 1):
    _product.product(z[:B], pl, np.ones(B, bool), z[:B].copy(), _product.CHUNK_ROWS)
x = np.ones(120)
_product._cols(pl.Bm, np.ones((120, 8)), np.ones((120, 8)), 8)
_product._row1(pl.BmT, x, x.copy())
_product._row2(pl.BmT, x, x, x.copy(), x.copy())
out = {}
for k in (_product._cols, _product._row1, _product._row2, _product.product):
    asm = "\\n".join(k.inspect_asm().values())
    out[k.__name__] = {op: asm.count(op) for op in ("vfmadd", "vfmsub", "vfnmadd", "vfnmsub", "mulpd", "mulsd")}
print(json.dumps(out))
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 mnemonics")
def test_no_fused_multiply_add_in_the_machine_code(tmp_path):
    """Without fastmath numba emits no 'contract' flag and LLVM fuses nothing: no FMA instruction in
    the compiled product (an FMA rounds once where a separate multiply and add round twice, so its
    use would make the bits depend on the compiler's choices). The kernels are vectorised (packed
    multiplies). Compiled afresh in a subprocess (a cached kernel carries no assembly)."""
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    res = subprocess.run(
        [sys.executable, "-c", _ASM_PROBE], capture_output=True, text=True, env=env, timeout=600, check=True
    )
    counts = json.loads(res.stdout.strip().splitlines()[-1])
    for name, c in counts.items():
        assert c["vfmadd"] == c["vfmsub"] == c["vfnmadd"] == c["vfnmsub"] == 0, (name, c)
    for name in ("_cols", "_row1", "_row2"):
        assert counts[name]["mulpd"] > 0, (name, counts[name])  # vectorised


def test_stale_engine_cache_is_dropped_when_the_product_changes(tmp_path, monkeypatch):
    """numba keys a cache by its own file only; the engine's kernels embed this module's code, so a
    changed _product.py drops their cached code (and only theirs)."""
    monkeypatch.setattr(_product._cols._cache, "_cache_path", str(tmp_path))
    (tmp_path / "_kernels.step_pre-1.py312.nbi").write_bytes(b"x")
    (tmp_path / "_kernels.step_pre-1.py312.1.nbc").write_bytes(b"x")
    (tmp_path / "_sdf_kernels.f-1.py312.nbi").write_bytes(b"x")
    (tmp_path / "_product.sha256").write_text("an older version")
    _product._drop_stale_engine_cache()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["_product.sha256", "_sdf_kernels.f-1.py312.nbi"]
    (tmp_path / "_kernels.step_pre-1.py312.nbi").write_bytes(b"x")
    _product._drop_stale_engine_cache()  # unchanged: kept
    assert (tmp_path / "_kernels.step_pre-1.py312.nbi").exists()


_MAPS_HASH = """
import hashlib
from swabsim.physics import ContactParams, SwabParams
from swabsim.physics.simulate import engine
e = engine(SwabParams(), ContactParams(), 1e-3)
print(hashlib.sha256(e.betaGT.tobytes() + e.W.tobytes() + e.V.tobytes()).hexdigest())
"""


def test_engine_maps_do_not_depend_on_blas_threads():
    """The engine's constant maps (betaGT, W, V) are summed in a fixed order, so one BLAS thread (as on
    a Dask worker) and several (one process) give the same bits; with BLAS products a sweep on Dask
    workers differed from the same sweep in one process (3245 of 4000 lines, 3 arrival times)."""
    import os
    import subprocess
    import sys

    out = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        r = subprocess.run(
            [sys.executable, "-c", _MAPS_HASH], env=env, capture_output=True, text=True, check=True
        )
        out.append(r.stdout.strip())
    assert out[0] == out[1] and len(out[0]) == 64


def test_matmul_sequential_is_the_product_summed_in_order():
    from swabsim.physics._product import matmul_sequential

    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(7, 5)), rng.normal(size=(5, 4))
    C = matmul_sequential(A, B)
    ref = np.zeros((7, 4))
    for i in range(7):
        for j in range(4):
            acc = 0.0
            for k in range(5):
                acc = acc + A[i, k] * B[k, j]
            ref[i, j] = acc
    assert np.array_equal(C, ref)
    np.testing.assert_allclose(C, A @ B, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="matmul_sequential"):
        matmul_sequential(A, A)
