"""The contact law and its solve (physics/contact.py, physics/_contact_solve.py): the paper's explicit
scheme against the implicit one, the complementarity solve, stiff tissue, squeezed swabs."""

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, SwabParams, simulate, simulate_batch
from swabsim.physics.fields import HalfSpaceField, SlitField

from .conftest import lines


def test_paper_explicit_scheme_blows_up_where_implicit_is_stable(tube):
    a, field, target = tube
    s, e = lines(a, 16, seed=2)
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


def test_contact_force_balances_push_at_rest():
    field = HalfSpaceField(point=(0.01, 0, 0), normal=(-1.0, 0, 0))
    r = simulate([0, 0, 0], [0.1, 0, 0], 0.05, field=field, target=None, time_limit=1.0, trace_every=0.01)
    assert r.trace.contact_force[-1] == pytest.approx(0.05, rel=1e-3)
    # penetration = f / lambda, lambda = E_t A / l_t = 6283 N/m
    lam = 1e6 * np.pi * 1e-6 / 5e-4
    assert r.final_tip[0] - (0.01 - 1e-3) == pytest.approx(0.05 / lam, rel=2e-2)


def test_coupling_bound_bounds_every_coupling_of_unit_normals():
    """The working-set solve skips the exact sum of couplings n_i . W_ij . n_j where a bound already
    leaves a point open (_contact_solve.couplings_bound): the bound must hold for every pair of sample
    points and any unit normals, and it must not be loose by orders (else it would skip nothing)."""
    from swabsim.physics import engine
    from swabsim.physics._contact_solve import couplings_bound

    W = engine().W
    Wb = couplings_bound(W)
    P = W.shape[0] // 3
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2000, 3))
    b = rng.normal(size=(2000, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    i = rng.integers(0, P, 2000)
    j = rng.integers(0, P, 2000)
    blocks = W.reshape(P, 3, P, 3)[i, :, j, :]  # (2000, 3, 3)
    c = np.abs(np.einsum("kc,kcd,kd->k", a, blocks, b))
    assert np.all(c <= Wb[i, j])
    # the spectral norm of each block (the largest coupling) is within sqrt(3) of the bound
    spec = np.linalg.norm(W.reshape(P, 3, P, 3).transpose(0, 2, 1, 3), ord=2, axis=(2, 3))
    assert np.all(Wb <= np.sqrt(3.0) * spec * (1 + 1e-6) + 1e-300)


@pytest.mark.parametrize("m", [1, 3, 4, 7, 21])
def test_sums_four_at_a_time_keep_the_bits_of_one_at_a_time(m):
    """The contact solve's sums over every candidate (the depths less friction's push, the end-of-step
    depths) run four candidates side by side (_less_pushed, _end_depths): each candidate's sum must be
    bitwise the one of the plain loop, in its order, for every count of candidates (the remainder
    too), on the engine's W."""
    from swabsim.physics import engine
    from swabsim.physics._contact_solve import _end_depths, _less_pushed

    W = engine().W
    P = W.shape[0] // 3
    rng = np.random.default_rng(m)
    pid = rng.choice(P, size=m, replace=m > P).astype(np.int64)
    n = rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ff = rng.normal(size=(m, 3)) * 1e-2
    fn = np.abs(rng.normal(size=m)) * 1e-1
    act = np.sort(rng.choice(m, size=max(1, m // 2), replace=False)).astype(np.int64)
    na = len(act)
    dpred = rng.normal(size=m) * 1e-4
    ids = rng.permutation(m).astype(np.int64)

    want_shift = dpred.copy()
    want_depth = np.zeros(m)
    for k in range(m):
        s = 0.0
        g = dpred[k]
        for l in act:
            for c in range(3):
                for d in range(3):
                    s += n[k, c] * W[3 * pid[k] + c, 3 * pid[l] + d] * ff[l, d]
            cpl = 0.0
            for c in range(3):
                for d in range(3):
                    cpl += n[k, c] * W[3 * pid[k] + c, 3 * pid[l] + d] * n[l, d]
            g -= cpl * fn[l]
        want_shift[k] -= s
        want_depth[ids[k]] = g

    got_shift = dpred.copy()
    _less_pushed(W, n, pid, ff, act, na, m, got_shift)
    got_depth = np.zeros(m)
    _end_depths(W, n, pid, fn, act, na, m, dpred, got_depth, ids)
    assert np.array_equal(got_shift, want_shift)
    assert np.array_equal(got_depth, want_depth)


@pytest.mark.parametrize("law", ["paper", "mucosa"])
def test_coupling_bound_skips_only_sums_that_cannot_matter(law):
    """The bound lets the working-set solve skip exact coupling sums; with an infinite bound it never
    skips. Both must give every result array bit for bit, on rows that press the narrow phantom's
    walls; a bound too small (0: every point predicted clear is left out) must change results, so
    that the comparison can fail."""
    from swabsim.physics.simulate import Engine

    a = get_anatomy("phantom_narrow")
    field, target = a.field(), a.target()
    s, e = lines(a, 12, seed=4)
    f = np.linspace(0.02, 0.2, 12)
    contact = ContactParams.preset(law)

    def run(scale):
        eng = Engine(contact=contact)
        if scale is not None:
            eng.kmodel = eng.kmodel._replace(Wb=np.full_like(eng.kmodel.Wb, scale))
        return eng.run(s, e, f, field, target, time_limit=1.0, early_stop=False)

    ref, never, wrong = run(None), run(np.inf), run(0.0)
    assert ref.contact_steps.sum() > 1000  # the rows are in contact most of the time
    for name in ("objective", "mean_contact_force_N", "max_contact_force_N", "final_tip", "steps"):
        assert np.array_equal(getattr(ref, name), getattr(never, name)), name
    assert not np.array_equal(ref.final_tip, wrong.final_tip)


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
