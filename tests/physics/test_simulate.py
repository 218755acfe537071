"""The engine (physics/simulate.py): batched == single (bitwise), the free step's product, the
statistics and the objective, the compiled and the Python loop, input errors."""

import json

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, simulate, simulate_batch
from swabsim.physics.fields import HalfSpaceField

from .conftest import lines


def test_batched_equals_single_to_1e_9(tube):
    a, field, target = tube
    s, e = lines(a, 12, seed=5)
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
    s, e = lines(a, 28, seed=7)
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


def test_bad_inputs_name_the_field(tube):
    _a, fld, target = tube
    with pytest.raises(ValueError, match="^end:"):
        simulate([0, 0, 0], [0, 0, 0], 0.08, field=fld, target=target)
    with pytest.raises(ValueError, match="^force:"):
        simulate([0, 0, 0], [0.1, 0, 0], float("inf"), field=fld, target=target)
    with pytest.raises(ValueError, match="^contact_scheme:"):
        ContactParams(scheme="semi")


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


def test_a_fast_push_is_sub_stepped_and_a_row_keeps_its_bits_in_any_batch(tube):
    """max_step_travel: a row whose push moves its points more than 0.25 r per step runs at dt / k;
    its k comes from its own force only, so it has the same bits alone, in a mixed batch, and run
    directly at dt / k; the paper's forces (<= 0.2 N) stay at dt."""
    from swabsim.physics import SwabParams
    from swabsim.physics.controllers import Controller
    from swabsim.physics.simulate import engine, substeps

    sw = SwabParams()
    # terminal speed f / alpha_x = f / 0.8; 0.25 r = 0.25 mm a step at dt = 1 ms: 0.2 N exactly at the limit
    k = substeps([0.001, 0.08, 0.2, 0.21, 0.6, 1.0], sw, Controller(), 1e-3, 0.25)
    assert k.tolist() == [1, 1, 1, 2, 3, 5]
    assert substeps([1.0], sw, Controller(), 1e-3, 0.0).tolist() == [1]
    assert substeps([1.0], sw, Controller(kind="velocity", speed=0.02), 1e-3, 0.25).tolist() == [1]
    assert substeps([0.05], sw, Controller(kind="admittance", force_limit=1.0), 1e-3, 0.25).tolist() == [5]
    # a force limit set on the constant push does not drive it: its own force does
    assert substeps([0.05], sw, Controller(force_limit=1.0), 1e-3, 0.25).tolist() == [1]
    with pytest.raises(ValueError, match="max_step_travel"):
        substeps([1.0], sw, Controller(), 1e-3, -1.0)

    a, field, target = tube
    s, e = lines(a, 4, seed=3)
    f = np.array([0.08, 0.6, 0.1, 1.0])
    rb = simulate_batch(s, e, f, field=field, target=target, time_limit=0.5)
    assert rb.dt_s.tolist() == [1e-3, 1e-3 / 3, 1e-3, 1e-3 / 5]
    assert rb.steps[1] == 1500 or rb.reached[1]  # 0.5 s at dt / 3
    for i in range(4):
        r = simulate(s[i], e[i], f[i], field=field, target=target, time_limit=0.5, record_trace=False)
        assert r.dt_s == rb.dt_s[i] and r.steps == rb.steps[i]
        assert r.objective == rb.objective[i] and r.max_contact_force_N == rb.max_contact_force_N[i]
    direct = engine(None, None, 1e-3 / 5).run(s[3:], e[3:], f[3:], field, target, time_limit=0.5)
    assert direct.objective[0] == rb.objective[3] and direct.steps[0] == rb.steps[3]
    # 0: every row at dt
    # the mucosa preset's default: 0.125 radii a step
    rm = simulate_batch(
        s, e, f, field=field, target=target, time_limit=0.05, contact=ContactParams.preset("mucosa")
    )
    assert rm.dt_s.tolist() == [1e-3, 1e-3 / 6, 1e-3, 1e-3 / 10]  # 0.1 N: 0.125 mm a step, at the limit
    r0 = simulate_batch(s, e, f, field=field, target=target, time_limit=0.5, max_step_travel=0.0)
    assert r0.dt_s.tolist() == [1e-3] * 4 and r0.objective[0] == rb.objective[0]


def test_start_overlap_is_the_tip_spheres_reach_into_tissue():
    """start_overlap_mm = radius - distance of the start to the wall (0 when clear), per row and in
    the single result; a wall at x = 0.5 mm overlaps a 1 mm tip started at x = 0 by 0.5 mm."""
    field = HalfSpaceField(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))  # tissue below z = 0
    starts = np.array([[0.0, 0.0, 0.0005], [0.0, 0.0, 0.003], [0.0, 0.0, 0.001]])
    ends = starts + [0.1, 0.0, 0.0]
    r = simulate_batch(starts, ends, np.full(3, 0.05), field=field, target=None, time_limit=0.01)
    assert r.start_overlap_mm == pytest.approx([0.5, 0.0, 0.0], abs=1e-9)
    one = simulate(starts[0], ends[0], 0.05, field=field, target=None, time_limit=0.01)
    assert one.start_overlap_mm == pytest.approx(0.5, abs=1e-9)
    assert one.to_json()["start_overlap_mm"] == pytest.approx(0.5, abs=1e-9)
