"""The mucosa law (physics/tissue.py, the segment-pivoting solve in _contact_solve.py), the escape and
compression statistics, and the early stop at rest (physics/_kernels.step_post)."""

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, SwabParams, simulate, simulate_batch
from swabsim.physics.tissue import contact_width_factor, sls_relaxation
from swabsim.physics.verify import CHECKS


@pytest.mark.parametrize(
    "check",
    ["mucosa_indentation", "mucosa_support", "mucosa_relaxation", "mucosa_energy", "mucosa_stability"],
)
def test_mucosa_verification_rows_pass(check):
    """The swabsim verify rows of the mucosa law (analytic indentation of a cylinder on a foundation
    to 1e-3, stiffening on the support at h to 1e-3, the standard linear solid's relaxation to 1e-9,
    energy <= push work at 1 N, stability for E_m 10 kPa - 10 MPa at dt 1 ms)."""
    rows = CHECKS[check]()
    assert rows and all(r["passed"] for r in rows), rows


def test_contact_width_is_a_cylinder_on_a_foundation():
    r = 1e-3
    for d in (0.1e-3, 0.25e-3, 0.5e-3):
        assert contact_width_factor(d, r) == pytest.approx((4 / 3) * np.sqrt(2 * r * d) / (2 * r), rel=1e-12)
    assert contact_width_factor(2e-3, r) == 1.0  # at most the swab's width
    assert contact_width_factor(0.0, r) > 0.0  # a first touch is not free


def test_relaxation_formula_limits():
    f = sls_relaxation([0.0, 1e3], 1e-4, kinf=100.0, tau=0.5, phi=0.25)
    assert f[0] == pytest.approx(1e-4 * 100.0 / 0.25) and f[1] == pytest.approx(1e-4 * 100.0)


class _Slab:
    """Air everywhere but a wall of thickness t at x in [a, a + t] (both faces open to air), exact signed
    distance: a thin septum between two cavities."""

    def __init__(self, a=0.02, t=1e-3, mucosa_thickness=None):
        self.a, self.t = a, t
        if mucosa_thickness is not None:
            self.mucosa_thickness = mucosa_thickness

    def query(self, points):
        x = np.asarray(points, float)[:, 0]
        front, back = self.a - x, x - (self.a + self.t)
        d = np.maximum(front, back)
        n = np.zeros((len(x), 3))
        n[:, 0] = np.where(front >= back, -1.0, 1.0)
        return d, n


def test_soft_spring_goes_through_a_thin_wall_and_is_flagged():
    """A bare soft spring (50 N/m) at 1 N with nothing behind it (wall_stop=False, the paper's field):
    the swab punches through a 1 mm wall; the run says so and ends there."""
    r = simulate([0, 0, 0], [0.1, 0, 0], 1.0, field=_Slab(), target=None, time_limit=0.5,
                 contact=ContactParams(stiffness=50.0, wall_stop=False), record_trace=False)  # fmt: skip
    assert r.escaped and "through" in r.escape_reason  # deeper than the swab's radius
    # when and where: the sphere centre at the step it was found, within two radii of the wall's
    # front face (x = 20 mm)
    assert 0.0 < r.escape_time_s <= 0.5
    assert 0.02 - 2 * SwabParams().radius <= r.escape_point[0] <= 0.021 + SwabParams().radius
    assert r.steps < 500  # the run ended at the escape


def test_the_stop_holds_a_soft_spring_in_front_of_a_thin_wall():
    """The same push with the stop behind the wall (the default): no point deeper than 0.9 r (plus
    1 N over the bone's 1e8 N/m), the tip in front of the wall, nothing flagged."""
    r = simulate([0, 0, 0], [0.1, 0, 0], 1.0, field=_Slab(), target=None, time_limit=0.5,
                 contact=ContactParams(stiffness=50.0), record_trace=False)  # fmt: skip
    assert not r.escaped and r.steps == round(0.5 / r.dt_s)  # 1 N runs at dt / 5 (max_step_travel)
    assert 0.89 < r.max_compression_mm < 0.91
    assert r.final_tip[0] < 0.02 - SwabParams().radius + 0.91e-3


def test_mucosa_over_its_support_holds_the_swab_at_a_thin_wall():
    """The same push with the mucosa law (layer 0.25 mm, half the wall's half-thickness): the support
    stops the swab, the tip stays in front of the wall, nothing is flagged, and the compression is
    within the layer plus the support's give."""
    r = simulate([0, 0, 0], [0.1, 0, 0], 1.0, field=_Slab(mucosa_thickness=0.25e-3), target=None,
                 time_limit=0.5, contact=ContactParams.preset("mucosa"), record_trace=False)  # fmt: skip
    assert not r.escaped and r.escape_reason is None
    # the support's give under the impact at 1.25 m/s, resolved at dt / 5: the swab's kinetic energy
    # (3e-4 kg) into the support under the tip (2.7e4 N/m) is 0.13 mm; measured 0.126 mm
    assert 0.25 < r.max_compression_mm < 0.25 + 0.15
    assert r.final_tip[0] < 0.02 - SwabParams().radius + 0.4e-3


def test_paper_law_compression_is_the_spring_force_over_lambda():
    """Head-on against a wall at 0.08 N: the compression the paper's spring holds is f / lambda."""
    from swabsim.physics.fields import HalfSpaceField

    r = simulate([0, 0, 0], [0.1, 0, 0], 0.08, field=HalfSpaceField(point=(0.02, 0, 0), normal=(-1, 0, 0)),
                 target=None, time_limit=1.0, record_trace=False)  # fmt: skip
    lam = ContactParams().spring(SwabParams().area)
    # the impact at terminal speed adds a little (measured 8 %)
    assert 1.0 <= r.max_compression_mm * 1e-3 / (0.08 / lam) <= 1.15
    assert not r.escaped


def test_mucosa_single_equals_batched_bitwise():
    """The layer's internal variables live per row: a batch gives each row exactly its single run."""
    a = get_anatomy("bent_tube")
    rng = np.random.default_rng(2)
    s, e = a.nostril.sample(rng, 6), a.target_ellipse.sample(rng, 6)
    f = rng.uniform(0.05, 1.0, 6)
    c = ContactParams.preset("mucosa")
    rb = simulate_batch(s, e, f, field=a.field(), target=a.target(), time_limit=1.0, contact=c)
    assert (rb.contact_steps > 0).sum() >= 4
    for i in (0, 3, 5):
        r = simulate(s[i], e[i], f[i], field=a.field(), target=a.target(), time_limit=1.0, contact=c,
                     record_trace=False)  # fmt: skip
        assert r.steps == rb.steps[i] and r.objective == rb.objective[i]
        assert r.max_compression_mm == rb.max_compression_mm[i]


def test_early_stop_changes_no_objective_and_saves_steps():
    """Phantom lines that wedge short of the target: stopping them at rest gives the same objective and
    reached flag as running them to 7 s (and mean energies within 1e-8), and saves row-steps."""
    a = get_anatomy("phantom")
    rng = np.random.default_rng(0)
    n = 24
    s, e = a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)
    f = rng.uniform(0.001, 0.2, n)
    kw = dict(field=a.field(), target=a.target(), time_limit=7.0)
    r1 = simulate_batch(s, e, f, early_stop=True, **kw)
    r0 = simulate_batch(s, e, f, early_stop=False, **kw)
    stopped = ~np.isnan(r1.stopped_at_rest_s)
    assert stopped.sum() >= 2 and not (stopped & r1.reached).any()
    np.testing.assert_array_equal(r1.reached, r0.reached)
    np.testing.assert_array_equal(r1.objective, r0.objective)
    np.testing.assert_array_equal(r1.steps, r0.steps)  # the stopped rows' steps are carried on
    rel = np.abs(r1.mean_strain_energy_J - r0.mean_strain_energy_J) / np.maximum(
        r0.mean_strain_energy_J, 1e-300
    )
    assert rel.max() < 1e-8
    assert np.isnan(r0.stopped_at_rest_s).all()


def test_stall_stop_changes_no_outcome_and_ends_the_vibrating_rows():
    """The first 128 lines of the 4000-line phantom sweep (seed 0, 0.001-0.2 N): about a quarter
    wedge and vibrate to 7 s (never at rest). The stall stop at 1 s ends them with the same reached
    flags, objectives and step counts as the full run; their response-force means, carried on at the
    stall's mean, stay within 2 % in the median (measured 4e-4 over the whole sweep)."""
    from swabsim.studies.sweep import sample_lines

    a = get_anatomy("phantom")
    s, e, f = sample_lines(a, 4000, 0.001, 0.2, 0)
    s, e, f = s[:128], e[:128], f[:128]
    kw = dict(field=a.field(), target=a.target(), time_limit=7.0)
    r0 = simulate_batch(s, e, f, **kw)  # the default: the exact rest stop only
    r1 = simulate_batch(s, e, f, stall_time=1.0, **kw)
    stalled = np.isfinite(r1.stopped_stalled_s)
    assert np.isnan(r0.stopped_stalled_s).all()
    assert stalled.sum() >= 15 and not (stalled & r1.reached).any()
    assert (r1.stopped_stalled_s[stalled] >= 1.0).all()
    np.testing.assert_array_equal(r1.reached, r0.reached)
    np.testing.assert_array_equal(r1.objective, r0.objective)
    np.testing.assert_array_equal(r1.time_to_reach_s, r0.time_to_reach_s)
    np.testing.assert_array_equal(r1.steps, r0.steps)  # the stalled rows' steps are carried on
    # rows the stall stop did not end are bit for bit the same
    for k in ("mean_contact_force_N", "mean_strain_energy_J", "contact_steps", "max_contact_force_N"):
        np.testing.assert_array_equal(getattr(r1, k)[~stalled], getattr(r0, k)[~stalled])
    x, y = r0.mean_contact_force_N[stalled], r1.mean_contact_force_N[stalled]
    rel = np.abs(y - x) / np.maximum(x, 1e-12)
    assert np.median(rel) < 0.02
    # the longest stall of a reaching line is far below the stop's 1 s (0.21 s over the whole sweep)
    assert r0.longest_stall_s[r0.reached].max() < 0.5


def test_stall_time_is_checked():
    a = get_anatomy("phantom")
    with pytest.raises(ValueError, match="stall_time"):
        simulate_batch([a.nostril.center], [a.target_ellipse.center], [0.05], field=a.field(),
                       target=a.target(), stall_time=-1.0)  # fmt: skip


def test_stall_stop_leaves_a_row_alone_while_it_dwells_after_arrival():
    """A row that reached and dwells (controller dwell) stands still at the back wall: the stall stop
    must not end it there (its statistics are those at arrival either way)."""
    from swabsim.physics.controllers import Controller

    a = get_anatomy("phantom")
    kw = dict(field=a.field(), target=a.target(), time_limit=3.0, controller=Controller(dwell=0.5))
    s, e = [a.nostril.center], [a.target_ellipse.center]
    r0 = simulate_batch(s, e, [0.08], **kw)
    r1 = simulate_batch(s, e, [0.08], stall_time=0.05, **kw)
    assert r0.reached[0] and r0.longest_stall_s[0] < 0.05  # it never stalls before it arrives
    assert np.isnan(r1.stopped_stalled_s).all()
    for k in (
        "reached",
        "time_to_reach_s",
        "objective",
        "mean_contact_force_N",
        "steps",
        "max_grasp_force_N",
    ):
        np.testing.assert_array_equal(getattr(r1, k), getattr(r0, k), err_msg=k)


def test_stall_stop_on_mucosa_waits_for_the_tissue_to_settle():
    """With the mucosa law the stall counts only while the tissue's creep left under its load is below
    the stall's 10 um. 24 phantom sweep lines, 3 s: with a relaxation time of 100 s the tissue never
    settles, so no stall ever counts past a few steps and nothing is ended; with 0.01 s it settles at
    once and the stall stop ends the wedged rows. Either way the outcomes are the full run's."""
    import dataclasses

    from swabsim.studies.sweep import sample_lines

    a = get_anatomy("phantom")
    s, e, f = sample_lines(a, 4000, 0.001, 0.2, 0)
    s, e, f = s[:24], e[:24], f[:24]
    kw = dict(field=a.field(), target=a.target(), time_limit=3.0)
    ended = {}
    for tau in (100.0, 0.01):
        c = dataclasses.replace(ContactParams.preset("mucosa"), relaxation_time=tau)
        r0 = simulate_batch(s, e, f, contact=c, **kw)
        r1 = simulate_batch(s, e, f, contact=c, stall_time=0.5, **kw)
        np.testing.assert_array_equal(r1.reached, r0.reached)
        np.testing.assert_array_equal(r1.objective, r0.objective)
        ended[tau] = int(np.isfinite(r1.stopped_stalled_s).sum())
        if tau == 100.0:
            assert r0.longest_stall_s.max() < 0.05  # measured 0.003 s
    assert ended[100.0] == 0 and ended[0.01] >= 3  # measured 6
