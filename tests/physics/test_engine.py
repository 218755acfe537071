"""The engine: batched == single, contact schemes, statistics, caching and input errors."""

import json

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, SwabParams, simulate, simulate_batch
from swabsim.physics.beam import BeamModel
from swabsim.physics.fields import HalfSpaceField, SlitField
from swabsim.physics.integrator import propagator


@pytest.fixture(scope="module")
def tube():
    a = get_anatomy("bent_tube")
    return a, a.field(), a.target()


def _lines(a, n, seed):
    rng = np.random.default_rng(seed)
    return a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)


def test_batched_equals_single_to_1e_9(tube):
    a, field, target = tube
    s, e = _lines(a, 12, seed=5)
    f = np.linspace(0.005, 0.2, 12)
    rb = simulate_batch(s, e, f, field=field, target=target, time_limit=2.0)
    assert rb.reached.sum() >= 6 and (rb.contact_steps > 0).sum() >= 6  # a real mix of outcomes
    for i in range(12):
        r = simulate(s[i], e[i], f[i], field=field, target=target, time_limit=2.0, record_trace=False)
        assert r.reached == rb.reached[i]
        assert r.steps == rb.steps[i]
        for key in ("objective", "mean_strain_energy_J", "max_contact_force_N", "mean_contact_force_N"):
            ref = getattr(rb, key)[i]
            assert abs(getattr(r, key) - ref) <= 1e-9 * max(abs(ref), 1e-300), (i, key)


def test_single_equals_batched_bitwise_on_the_phantom_for_any_batch_size():
    """24 insertions (not a multiple of the BLAS chunk), 7 s on the shipped phantom: the single runs
    give exactly the batch's numbers. (With one BLAS product over the whole batch, a last-bit
    difference grew into a different arrival step: 939 vs 931 steps, measured.)"""
    a = get_anatomy("phantom")
    field, target = a.field(), a.target()
    rng = np.random.default_rng(1)
    s, e = a.nostril.sample(rng, 24), a.target_ellipse.sample(rng, 24)
    f = rng.uniform(0.005, 0.2, 24)
    rb = simulate_batch(s, e, f, field=field, target=target, time_limit=7.0)
    assert rb.reached.sum() >= 12 and (rb.contact_steps > 0).sum() >= 12
    for i in (0, 5, 11, 17, 23):
        r = simulate(s[i], e[i], f[i], field=field, target=target, time_limit=7.0, record_trace=False)
        assert r.steps == rb.steps[i]
        assert r.objective == rb.objective[i] and r.max_contact_force_N == rb.max_contact_force_N[i]


def test_product_tuning_changes_no_bit(tube):
    """The free step's product has no modes: the rows per column product (Engine.product_chunk)
    and the row form for a few rows (below _product.ROW_FORM_BELOW alive rows) change no bit of a
    batched run, and a single run equals its row of the batch."""
    from swabsim.physics import _product
    from swabsim.physics.simulate import Engine

    a, field, target = tube
    s, e = _lines(a, 28, seed=7)
    f = np.linspace(0.02, 0.2, 28)
    eng = Engine()
    ref = eng.run(s, e, f, field, target, time_limit=1.0)
    assert (ref.contact_steps > 0).sum() >= 6 and ref.reached.sum() >= 2  # rows leave the batch
    assert len(ref) >= _product.ROW_FORM_BELOW  # starts in the column form
    for chunk in (1, 5, 28):
        eng.product_chunk = chunk
        r = eng.run(s, e, f, field, target, time_limit=1.0)
        for key in ("objective", "steps", "final_tip", "max_contact_force_N", "mean_strain_energy_J"):
            np.testing.assert_array_equal(getattr(r, key), getattr(ref, key), err_msg=f"{key} chunk {chunk}")
    for i in (0, 13, 27):
        r1 = eng.run(s[i : i + 1], e[i : i + 1], f[i : i + 1], field, target, time_limit=1.0)
        assert r1.steps[0] == ref.steps[i] and r1.objective[0] == ref.objective[i]
        np.testing.assert_array_equal(r1.final_tip[0], ref.final_tip[i])


def test_paper_explicit_scheme_blows_up_where_implicit_is_stable(tube):
    a, field, target = tube
    s, e = _lines(a, 16, seed=2)
    f = np.full(16, 0.08)
    explicit = simulate_batch(
        s, e, f, field=field, target=target, time_limit=1.5, contact=ContactParams(scheme="explicit")
    )
    implicit = simulate_batch(s, e, f, field=field, target=target, time_limit=1.5)
    # the explicit scheme's instability throws points through the tube's wall: those rows end there,
    # flagged escaped (through the wall, deeper than the swab's radius), before their energy diverges
    assert (explicit.diverged | explicit.escaped).any()
    assert explicit.max_compression_mm.max() > 1.0  # deeper than the swab's radius (1 mm)
    assert not implicit.diverged.any() and not implicit.escaped.any()
    assert np.nanmax(implicit.max_strain_energy_J) < 1e-3


def test_unreached_insertion_gets_penalty_and_statistics(tube):
    a, field, target = tube
    r = simulate(a.nostril.center, a.target_ellipse.center, 0.002, field=field, target=target, time_limit=0.5)
    assert not r.reached and r.objective == 1000.0 and r.time_to_reach_s is None
    assert r.steps == 500
    assert r.mean_strain_energy_J >= 0


def test_objective_is_time_averaged_strain_energy(tube):
    a, field, target = tube
    r = simulate(
        a.nostril.center,
        np.asarray(a.target_ellipse.center) + [0, 0, -0.002],
        0.08,
        field=field,
        target=target,
        trace_every=0.001,
    )
    assert r.reached
    # the trace samples U every step: its mean over the insertion is the objective (Algorithm 1)
    assert np.mean(r.trace.energy) == pytest.approx(r.objective, rel=1e-9)
    assert r.trace.nodes.shape == (r.steps, 31, 3)
    # mean contact force is the time average of the sum of point force magnitudes
    assert np.mean(r.trace.contact_force) == pytest.approx(r.mean_contact_force_N, rel=1e-9)
    assert r.trace.contact_force.max() == pytest.approx(r.max_contact_force_N, rel=1e-12)
    json.dumps(r.trace.to_json())


def test_tip_starts_at_start_and_grasp_moves_along_axis():
    field = HalfSpaceField(point=(1.0, 0, 0), normal=(-1.0, 0, 0))  # far away: free flight
    start, end = np.array([0.01, 0.02, 0.03]), np.array([0.11, 0.02, 0.03])
    r = simulate(start, end, 0.08, field=field, target=None, time_limit=0.5, trace_every=0.001)
    assert np.allclose(r.trace.nodes[0, -1], start, atol=1e-12)
    assert np.allclose(r.trace.nodes[0, 0], start - [0.15, 0, 0], atol=1e-12)
    # free flight: 0.5 s at f_a / alpha_x = 0.1 m/s, less the start-up transient
    moved = r.trace.nodes[-1, -1] - start
    assert moved[0] == pytest.approx(0.1 * 0.499, rel=2e-3)
    assert np.allclose(moved[1:], 0.0, atol=1e-12)
    assert r.contact_steps == 0 and r.mean_strain_energy_J < 1e-12


def test_contact_force_balances_push_at_rest():
    field = HalfSpaceField(point=(0.01, 0, 0), normal=(-1.0, 0, 0))
    r = simulate([0, 0, 0], [0.1, 0, 0], 0.05, field=field, target=None, time_limit=1.0, trace_every=0.01)
    assert r.trace.contact_force[-1] == pytest.approx(0.05, rel=1e-3)
    # penetration = f / lambda, lambda = E_t A / l_t = 6283 N/m
    lam = 1e6 * np.pi * 1e-6 / 5e-4
    assert r.final_tip[0] - (0.01 - 1e-3) == pytest.approx(0.05 / lam, rel=2e-2)


def test_propagators_cached_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("SWABSIM_CACHE_DIR", str(tmp_path))
    p = SwabParams(nodes=7, length=0.1)
    P1 = propagator(p, 7e-4)
    files = list((tmp_path / "propagators").glob("*.npz"))
    assert len(files) == 1
    from swabsim.physics import integrator

    integrator._propagator.cache_clear()
    P2 = propagator(p, 7e-4)  # from disk
    assert np.array_equal(P1.Phi, P2.Phi) and np.array_equal(P1.beta, P2.beta)
    files[0].write_bytes(b"garbage")  # a corrupt entry is recomputed, not trusted
    integrator._propagator.cache_clear()
    P3 = propagator(p, 7e-4)
    assert np.allclose(P3.Phi, P1.Phi, rtol=0, atol=1e-15)


def test_strain_energy_matches_quadratic_form():
    m = BeamModel(SwabParams(nodes=11))
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, m.nq)) * 1e-4
    U = m.strain_energy(q)
    for i in range(3):
        k = q[i, 1:]
        assert U[i] == pytest.approx(0.5 * k @ m.K_kappa @ k, rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(nodes=4), "nodes"),
        (dict(length=-1.0), "length"),
        (dict(radius=float("nan")), "radius"),
    ],
)
def test_bad_swab_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        SwabParams(**kwargs)


def test_bad_inputs_name_the_field(tube):
    _a, fld, target = tube
    with pytest.raises(ValueError, match="^end:"):
        simulate([0, 0, 0], [0, 0, 0], 0.08, field=fld, target=target)
    with pytest.raises(ValueError, match="^force:"):
        simulate([0, 0, 0], [0.1, 0, 0], float("inf"), field=fld, target=target)
    with pytest.raises(ValueError, match="^contact_scheme:"):
        ContactParams(scheme="semi")


def test_contact_solve_is_a_full_complementarity_problem():
    """A point that is clear of tissue by itself but pushed in by another contact's force joins the
    solve: at the solution every point either carries f = lam * (end-of-step depth) > 0 or has f = 0
    and a non-positive end-of-step depth."""
    from swabsim.physics._contact_solve import _solve_active

    lam = 6283.0
    # two points coupled through the beam: a force at one moves the other the opposite way
    C = np.array([[1e-3, -8e-4, 0.0], [-8e-4, 1e-3, 0.0], [0.0, 0.0, 2e-3]])
    rhs = np.array([1e-3, -2e-4, -1e-3])  # point 1 is predicted clear without the other contacts
    f = _solve_active(C, rhs, lam, 3)
    end_depth = rhs - C @ f
    assert f[1] > 0  # pushed in by point 0's contact force
    for k in range(3):
        if f[k] > 0:
            assert f[k] == pytest.approx(lam * end_depth[k], rel=1e-9)
        else:
            assert f[k] == 0 and end_depth[k] <= 1e-15
    assert f[2] == 0
    # the old solve (only points with rhs > 0) left point 1 out and let it end 0.35 mm deep
    only0 = lam * rhs[0] / (1 + lam * C[0, 0])
    assert rhs[1] - C[1, 0] * only0 > 3e-4


@pytest.mark.parametrize("dt", [1e-3, 2e-3])
def test_stiff_tissue_stable_over_a_wide_spread_of_angles(dt):
    """Bent tube, 15 angles from -12 to +16 deg, starts at the mouth and 20 mm in, f_a 0.08 and
    0.5 N, lambda 6283 and 1e5 N/m: no run stores more than 1e-2 J (they store ~1e-3 J). Before the
    full complementarity solve, runs here reached 5-47 J."""
    from swabsim.physics import verify

    field, tgt, _ = verify._bent_tube_case()
    angles = np.arange(-12, 17, 2)
    worst = 0.0
    for sx in (0.0, 0.02):
        start = np.array([sx, 0.0, 0.0])
        ends = np.array([start + [0.08, 0.0, 0.08 * np.tan(np.deg2rad(a))] for a in angles])
        starts = np.repeat(start[None], len(ends), axis=0)
        for fa in (0.08, 0.5):
            for lam in (6283.0, 1e5):
                r = simulate_batch(
                    starts,
                    ends,
                    np.full(len(ends), fa),
                    field=field,
                    target=tgt,
                    dt=dt,
                    contact=ContactParams(stiffness=lam),
                    time_limit=1.0,
                )
                assert not r.diverged.any()
                assert (r.contact_steps > 0).sum() >= len(ends) - 2
                worst = max(worst, float(np.max(r.max_strain_energy_J)))
    assert worst < 1e-2, worst


@pytest.mark.parametrize("field_cls, bound", [("BentTubeField", 1.0), ("NarrowTubeField", 1.07)])
def test_analytic_fields_are_lipschitz_in_air_and_in_front_of_the_head(field_cls, bound):
    """The engine skips queries by the bound distance(now) >= distance(then) - L |moved| (L = 2):
    the analytic fields must not jump, in particular across x = 0 where the head begins."""
    from swabsim.physics import fields

    f = getattr(fields, field_cls)()
    rng = np.random.default_rng(0)
    a = rng.uniform([-0.01, -0.005, -0.005], [0.02, 0.005, 0.005], size=(20000, 3))
    b = a + rng.normal(scale=1e-3, size=a.shape)
    da, na = f.query(a)
    db, _ = f.query(b)
    air = (da > 0) & (db > 0)
    assert air.sum() > 5000 and (a[air, 0] < 0).sum() > 1000
    ratio = np.abs(da[air] - db[air]) / np.linalg.norm(a[air] - b[air], axis=1)
    assert ratio.max() <= bound * (1 + 1e-9), ratio.max()
    np.testing.assert_allclose(np.linalg.norm(na, axis=1), 1.0, rtol=1e-12)


def test_swab_entering_the_head_from_in_front_of_it_meets_the_wall(tube):
    """A line that starts 20 mm in front of the bent tube and runs into its wall: the tip must be
    stopped by the wall (a constant 'far' distance in front of the head used to hide the wall from
    the query skipping)."""
    from swabsim.physics.fields import BentTubeField

    field = BentTubeField()
    start = np.array([-0.02, 0.0, 0.0])
    end = np.array([0.03, 0.0, 0.012])  # hits the tube wall (radius 4 mm) at x ~ 0.0
    r = simulate(start, end, 0.08, field=field, target=None, time_limit=1.0, trace_every=0.01)
    assert r.contact_steps > 100
    d, _ = field.query(np.asarray(r.trace.nodes[-1]))
    assert d.min() > 1e-3 - 0.5e-3  # no node more than 0.5 mm into tissue (swab radius 1 mm)


def test_compiled_loop_equals_the_python_loop():
    """A field with a compiled query runs the whole time loop compiled; wrapped so that only its
    Python query is visible, it runs the per-step Python loop: the same numbers and traces, bitwise."""

    class PythonOnly:
        def __init__(self, f):
            self.f = f

        def query(self, p):
            return self.f.query(p)

    for name in ("phantom", "bent_tube"):
        a = get_anatomy(name)
        field, target = a.field(), a.target()
        assert hasattr(field, "kernel_spec")
        rng = np.random.default_rng(3)
        s, e = a.nostril.sample(rng, 6), a.target_ellipse.sample(rng, 6)
        f = rng.uniform(0.005, 0.2, 6)
        r1 = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0)
        r2 = simulate_batch(s, e, f, field=PythonOnly(field), target=target, time_limit=3.0)
        assert (r1.contact_steps > 0).sum() >= 3
        for key in ("objective", "steps", "max_contact_force_N", "final_tip", "contact_count"):
            np.testing.assert_array_equal(getattr(r1, key), getattr(r2, key))
        t1 = simulate(s[0], e[0], f[0], field=field, target=target, time_limit=1.0).trace
        t2 = simulate(s[0], e[0], f[0], field=PythonOnly(field), target=target, time_limit=1.0).trace
        for key in ("t", "nodes", "forces", "energy", "contact"):
            np.testing.assert_array_equal(getattr(t1, key), getattr(t2, key))


def _Slit(width):
    return SlitField(width)


@pytest.mark.parametrize("angle_deg, dt", [(3, 1e-3), (8, 1e-3), (8, 2e-3)])
def test_swab_jammed_in_a_slit_narrower_than_itself_stays_calm(angle_deg, dt):
    """A 1.9 mm slit, the tip starting 2 mm inside it (squeezed 0.05 mm by each wall), pushed at
    0.08 N a few degrees off the slit's axis for 3 s. Both walls act on each squeezed sphere (the
    probe across the sphere finds the second wall), and the material damping absorbs what the held
    contact forces put into the unresolved bending modes. Measured: at most 1.0e-5 J stored (the
    initial squeeze holds 7.9e-6 J per sphere and wall), no backward slip over 0.3 mm. Without the
    material damping the same runs reach 1.6e-3 to 3.2e-3 J (as on the real CBCT case, where the
    swab was then thrown out of the nose)."""
    t = np.radians(angle_deg)
    end = [0.1 * np.cos(t), 0.1 * np.sin(t), 0.0]
    runs = {}
    for bk in (0.0, SwabParams().stiffness_damping):
        r = simulate(
            [0.002, 0, 0],
            end,
            0.08,
            field=_Slit(1.9e-3),
            target=None,
            dt=dt,
            time_limit=3.0,
            trace_every=0.01,
            swab=SwabParams(stiffness_damping=bk),
        )
        base = r.trace.nodes[:, 0, 0] - r.trace.nodes[0, 0, 0]
        runs[bk] = (
            r.max_strain_energy_J,
            (np.maximum.accumulate(base) - base).max(),
            r.contact_steps / r.steps,
        )
    U, back, in_contact = runs[SwabParams().stiffness_damping]
    assert in_contact > 0.9  # jammed: in contact the whole time
    assert U < 3e-5 and back < 0.5e-3, runs
    assert SwabParams().stiffness_damping == 5e-5
    if dt == 1e-3:
        # the failure this guards against (measured 6.3e-4 J; 1.6e-3 J before the stop behind the walls)
        assert runs[0.0][0] > 3e-4


def test_warmup_command_compiles_every_engine_path():
    """``swabsim warmup`` (run by scripts/test.sh and swabsim serve) exits 0; afterwards a first
    simulation in a fresh process finds the kernels in numba's cache."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "swabsim", "warmup"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0 and "engine kernels ready" in out.stdout, out.stderr
    code = (
        "import numpy as np; from swabsim.physics import simulate; from swabsim.physics.verify import "
        "_bent_tube_case; from swabsim.physics import _kernels as K; f, t, _ = _bent_tube_case(); "
        "simulate(np.zeros(3), [0.07, 0, 0.01], 0.1, field=f, target=t, time_limit=0.02); "
        "st = K.run_steps.stats; print(sum(st.cache_hits.values()), sum(st.cache_misses.values()))"
    )
    hits, misses = map(
        int,
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True
        ).stdout.split()[-2:],
    )
    assert hits >= 1 and misses == 0, (hits, misses)  # loaded from the cache, not compiled


def test_sphere_squeezed_in_a_slit_is_pushed_by_both_walls():
    """The probe across a sphere near tissue finds the wall behind it: a swab tip squeezed into a
    1.9 mm slit (0.05 mm into each wall when centred) is held by two opposing forces, so the total
    force magnitude is large (measured 0.80 N over the two spheres in contact) while the net
    transverse force nearly cancels (measured 0.025 N). With the nearer wall alone the tip's force
    would be one-sided: net ~ total."""
    r = simulate(
        [0.004, 2e-5, 0.0],
        [0.1, 2e-5, 0.0],
        0.01,
        field=_Slit(1.9e-3),
        target=None,
        time_limit=0.3,
        trace_every=0.001,
    )
    tr = r.trace
    total = tr.contact_force[-1]
    net = abs(tr.forces[-1, :, 1].sum())
    assert total > 0.6, total  # 2 lambda (r - w/2) = 0.63 N on the tip sphere alone
    assert net < 0.1 * total, (net, total)
    assert abs(tr.nodes[-1, -1, 1]) < 0.05e-3  # the tip stays between the walls
