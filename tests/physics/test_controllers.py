"""Controllers on the grasp (physics/controllers.py): the default constant force unchanged bit for bit,
the velocity servo and the admittance against analytic results, the abort, the dwell, the early stop."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, SwabParams, simulate, simulate_batch
from swabsim.physics.controllers import Controller
from swabsim.physics.integrator import propagator

GOLDEN = Path(__file__).parent / "data" / "constant_force_golden.npz"
KEYS = (
    "reached", "time_to_reach_s", "mean_strain_energy_J", "objective", "max_contact_force_N",
    "mean_contact_force_N", "max_strain_energy_J", "contact_count", "contact_steps", "steps", "diverged",
    "final_tip", "max_compression_mm", "escaped", "escape_code", "stopped_at_rest_s",
)  # fmt: skip


@pytest.fixture(scope="module")
def golden():
    g = np.load(GOLDEN)
    p = propagator(SwabParams(), 1e-3)
    sha = hashlib.sha256(p.Phi.tobytes() + p.beta.tobytes()).hexdigest()
    if sha != str(g["propagator_sha256"]):
        pytest.skip("this machine's LAPACK gives other propagator bits than the one that wrote the file")
    return g


def test_default_path_equals_the_engine_before_the_controllers_bitwise(golden):
    """data/constant_force_golden.npz (data/make_golden.py): the engine's arrays at the commit it
    records (586a4d5, main before the controllers landed; written again at 9b30e5e after the
    sub-stepping of fast pushes, and at 2137cb8 after the maps' fixed-order sums: make_golden.py): 10 phantom lines (reached, wedged and stopped at rest),
    4 on the mucosa law, a bent tube trace. The default path (and an explicit constant-force
    controller) gives the same bits. (A deliberate change of the physics writes the file again.)"""
    a = get_anatomy("phantom")
    field, target = a.field(), a.target()
    s, e, f = golden["phantom_s"], golden["phantom_e"], golden["phantom_f"]
    for ctl in (None, Controller("constant-force")):
        r = simulate_batch(s, e, f, field=field, target=target, time_limit=4.0, controller=ctl)
        for k in KEYS:
            np.testing.assert_array_equal(np.asarray(getattr(r, k)), golden["phantom_" + k], err_msg=k)
    assert golden["phantom_reached"].sum() >= 4 and (~golden["phantom_reached"]).sum() >= 4
    r = simulate_batch(
        s[:4],
        e[:4],
        f[:4] * 2,
        field=field,
        target=target,
        time_limit=2.0,
        contact=ContactParams.preset("mucosa"),
    )
    for k in KEYS:
        np.testing.assert_array_equal(np.asarray(getattr(r, k)), golden["mucosa_" + k], err_msg=k)
    t = get_anatomy("bent_tube")
    one = simulate(
        golden["tube_s"][0], golden["tube_e"][0], 0.05, field=t.field(), target=t.target(), time_limit=1.5
    )
    for k in ("t", "nodes", "energy", "contact_force"):
        np.testing.assert_array_equal(getattr(one.trace, k), golden["tube_trace_" + k], err_msg=k)


@pytest.fixture(scope="module")
def phantom():
    a = get_anatomy("phantom")
    rng = np.random.default_rng(4)
    n = 12
    return a.field(), a.target(), a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)


def test_a_saturated_servo_is_the_constant_push_bitwise(phantom):
    """The per-step grasp force path (the servo's f_a u, computed in the kernel) at a force pinned to
    its limit gives the constant-force path's bits: the machinery adds nothing of its own."""
    field, target, s, e = phantom
    f = np.linspace(0.02, 0.3, len(s))
    ref = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0)
    # the speed is out of reach: the servo sits at +limit = the run's force every step
    c = Controller("velocity", speed=100.0, ramp_time=0.0)
    r = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0, controller=c)
    for k in KEYS:
        np.testing.assert_array_equal(np.asarray(getattr(r, k)), np.asarray(getattr(ref, k)), err_msg=k)
    assert ref.reached.sum() >= 3 and (~ref.reached).sum() >= 3
    np.testing.assert_array_equal(r.max_grasp_force_N, ref.max_grasp_force_N)


def test_velocity_servo_in_free_air_reaches_the_speed_with_the_base_friction_force():
    """Free air: the end-of-step velocity is the command (ramp, then 0.05 m/s) and the force is
    alpha_x v (0.04 N) to rounding; the commanded depth is the trapezoid of the command."""
    swab = SwabParams()
    for ramp in (0.0, 0.05):
        c = Controller("velocity", speed=0.05, ramp_time=ramp)
        r = simulate(
            [0, 0, 0],
            [0.1, 0, 0],
            1.0,
            field=None,
            target=None,
            time_limit=0.3,
            trace_every=1e-3,
            controller=c,
        )
        tr = r.trace
        late = tr.t >= 0.1
        np.testing.assert_allclose(tr.grasp_velocity[late], 0.05, rtol=1e-12)
        np.testing.assert_allclose(tr.grasp_force_command[late], swab.base_friction * 0.05, rtol=1e-10)
        np.testing.assert_allclose(tr.force_depth[late, 1], 0.0, atol=1e-12)  # the sensor: no load
        np.testing.assert_allclose(
            tr.commanded_velocity[1:], 0.05 * np.minimum(1, tr.t[1:] / ramp) if ramp else 0.05
        )
        # the depth follows the command to within the first step's lag (the swab starts at rest)
        assert np.abs(tr.commanded_depth[late] - tr.force_depth[late, 0]).max() < 2e-5
        assert r.max_grasp_force_N < 4e-3 and not r.aborted


def test_admittance_against_a_wall_converges_to_the_analytic_equilibrium():
    """Tip first against a flat wall 20 mm ahead: the grasp comes to rest at
    x = (K x_ref + k x_c) / (K + k) with F_g = K k (x_ref - x_c) / (K + k), k the series stiffness of the
    tissue spring and the shaft, x_c = 19 mm (the tip sphere touches); the sensor reads the wall force."""
    from swabsim.physics.fields import HalfSpaceField

    swab, contact = SwabParams(), ContactParams()
    field = HalfSpaceField(point=(0.02, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    c = Controller("admittance", admittance=(0.5, 10.0, 20.0), reference_depth=0.03)
    r = simulate([0, 0, 0], [0.1, 0, 0], 1.0, field=field, target=None, time_limit=3.0, controller=c)
    K = c.admittance[2]
    k = 1.0 / (1.0 / contact.spring(swab.area) + swab.length / (swab.youngs_modulus * swab.area))
    xc = 0.02 - swab.radius
    x_eq, F_eq = (K * 0.03 + k * xc) / (K + k), K * k * (0.03 - xc) / (K + k)
    x, Fg = r.trace.force_depth[-1]
    assert abs(Fg / F_eq - 1) < 1e-9 and abs(x - x_eq) < 1e-12
    assert abs(r.trace.contact_force[-1] / F_eq - 1) < 1e-9
    assert abs(r.trace.commanded_velocity[-1]) < 1e-9


def test_constant_push_on_a_wall_the_sensor_reads_the_push():
    from swabsim.physics.fields import HalfSpaceField

    field = HalfSpaceField(point=(0.02, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    r = simulate([0, 0, 0], [0.1, 0, 0], 0.08, field=field, target=None, time_limit=2.0)
    assert abs(r.trace.force_depth[-1, 1] / 0.08 - 1) < 1e-9
    assert r.max_grasp_force_N >= 0.08 and not r.aborted


@pytest.mark.parametrize(
    "ctl, force", [(Controller(abort_force=0.3), 0.5), (Controller("velocity", abort_force=0.3), 1.0)]
)
def test_abort_stops_within_one_step_of_the_limit(phantom, ctl, force):
    """--abort-force 0.3: every reading before the abort is at most 0.3 N, so the largest (the one
    that ended the run) exceeds 0.3 N by at most that last step's change."""
    field, target, s, e = phantom
    f = np.full(len(s), force)
    r = simulate_batch(
        s,
        e,
        f,
        field=field,
        target=target,
        time_limit=3.0,
        controller=ctl,
        record_trace=True,
        trace_every=1e-5,  # every step (a fast push runs at dt / k: max_step_travel)
    )
    assert r.aborted.sum() >= 3
    for b in range(len(s)):
        fg = r.traces[b].force_depth[:, 1]
        if r.aborted[b]:
            assert fg.max() <= 0.3 < r.max_grasp_force_N[b]
            step_change = r.max_grasp_force_N[b] - fg[-1]
            assert r.max_grasp_force_N[b] - 0.3 <= step_change
            assert r.traces[b].t[-1] == pytest.approx(r.abort_time_s[b] - r.dt_s[b])
            assert not r.reached[b] and r.row(b)["abort_reason"].startswith("the axial force")
        else:
            assert r.max_grasp_force_N[b] <= 0.3 and np.isnan(r.abort_time_s[b])


def test_dwell_changes_no_statistic_and_feeds_the_detector(phantom):
    """0.3 s after the arrival with the controller on: the statistics are those at arrival, bitwise;
    the trace goes on (the tip meets the back wall: the force rises) and the detector can fire."""
    field, target, s, e = phantom
    f = np.full(len(s), 0.1)
    ref = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0)
    r = simulate_batch(
        s,
        e,
        f,
        field=field,
        target=target,
        time_limit=3.0,
        controller=Controller(dwell=0.3),
        record_trace=True,
    )
    for k in KEYS:
        np.testing.assert_array_equal(np.asarray(getattr(r, k)), np.asarray(getattr(ref, k)), err_msg=k)
    hit = np.nonzero(ref.reached)[0]
    assert len(hit) >= 3
    detected_after = 0
    for b in hit:
        tr = r.traces[b]
        assert tr.t[-1] > ref.time_to_reach_s[b] + 0.25  # it went on
        after = tr.force_depth[tr.t > ref.time_to_reach_s[b], 1]
        assert after.max() > 0.09  # against the back wall the sensor reads the push
        detected_after += r.arrival_detected_s[b] >= ref.time_to_reach_s[b]
    assert detected_after >= 2
    assert np.isnan(ref.arrival_detected_s[hit]).sum() >= 2  # without the dwell it sees no wall


def test_detector_is_the_documented_formula(phantom):
    """The kernel's detection step equals the formula of controllers.py applied to the sensor trace."""
    field, target, s, e = phantom
    c = Controller("velocity", dwell=0.2)
    r = simulate_batch(
        s,
        e,
        np.full(len(s), 0.3),
        field=field,
        target=target,
        time_limit=2.5,
        controller=c,
        record_trace=True,
        trace_every=1e-3,
    )
    W = round(c.detect_window / 1e-3)
    fired = 0
    for b in range(len(s)):
        fg = r.traces[b].force_depth[:, 1]
        want = None
        for k in range(2 * W, len(fg)):
            if fg[k - W + 1 : k + 1].min() - fg[k - 2 * W + 1 : k - W + 1].mean() >= c.detect_rise - 1e-15:
                want = k * 1e-3
                break
        got = r.arrival_detected_s[b]
        if want is None:
            assert np.isnan(got) or got >= r.traces[b].t[-1]  # (or at the very last step, not in the trace)
        else:
            fired += 1
            assert got == pytest.approx(want, abs=1e-12)
    assert fired >= 4


def test_early_stop_stays_correct_with_a_servo(phantom):
    """A velocity servo pinned at its limit against a jam is a constant push: the early stop still
    ends such rows, and every result is the one of the full run (energies to 1e-9)."""
    field, target, s, e = phantom
    c = Controller("velocity", speed=0.05)
    f = np.full(len(s), 0.15)
    a = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0, controller=c)
    b = simulate_batch(s, e, f, field=field, target=target, time_limit=3.0, controller=c, early_stop=False)
    assert np.isfinite(a.stopped_at_rest_s).sum() >= 2 and np.isnan(b.stopped_at_rest_s).all()
    for k in (
        "reached",
        "time_to_reach_s",
        "objective",
        "steps",
        "contact_count",
        "max_grasp_force_N",
        "aborted",
    ):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    np.testing.assert_allclose(a.mean_strain_energy_J, b.mean_strain_energy_J, rtol=1e-9)
    np.testing.assert_allclose(a.mean_contact_force_N, b.mean_contact_force_N, rtol=1e-9)
    np.testing.assert_array_equal(np.isnan(a.arrival_detected_s), np.isnan(b.arrival_detected_s))


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"kind": "pid"}, "controller"),
        ({"speed": 0.0}, "speed"),
        ({"speed": -1.0}, "speed"),
        ({"force_limit": 0.0}, "force_limit"),
        ({"abort_force": -0.1}, "abort_force"),
        ({"admittance": (0.5, 0.0, 20.0)}, "admittance B"),
        ({"admittance": (1.0, 2.0)}, "admittance"),
        ({"detect_window": float("nan")}, "detect_window"),
        ({"dwell": -1.0}, "dwell"),
    ],
)
def test_bad_controller_names_the_field(kw, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        Controller(**kw)


def test_results_carry_the_controller_keys():
    r = simulate([0, 0, 0], [0.1, 0, 0], 0.05, field=None, target=None, time_limit=0.05)
    d = r.to_json()
    for k in (
        "max_grasp_force_N",
        "aborted",
        "abort_time_s",
        "abort_reason",
        "arrival_detected_s",
    ):
        assert k in d
    j = r.trace.to_json()
    assert len(j["force_depth"]) == len(j["t"]) and len(j["force_depth"][0]) == 2
    assert j["commanded_velocity"][0] is None  # constant force: no commanded motion
