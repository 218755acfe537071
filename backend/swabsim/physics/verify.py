"""Verification of the swab model against analytic results (``swabsim verify``; also the tests).

Each check returns rows {quantity, analytic, model, rel_error, tolerance, passed}. The tolerances are
the issue's acceptance limits.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.integrate import solve_ivp

from .beam import BeamModel, SwabParams, paper_energy_matrix
from .contact import STOP_FRACTION, ContactParams
from .fields import BentTubeField, EllipseTarget, HalfSpaceField, SlitField
from .integrator import continuous_system, propagator
from .simulate import simulate, simulate_batch
from .tissue import contact_width_factor, law_affine, law_update, sls_coefficients

__all__ = ["CHECKS", "run_verification"]

BETA_L = (1.8751040687, 4.6940911330, 7.8547574382)


def _row(quantity, analytic, model, tol, rel=None):
    rel = abs(model - analytic) / abs(analytic) if rel is None else rel
    return {
        "quantity": quantity,
        "analytic": float(analytic),
        "model": float(model),
        "rel_error": float(rel),
        "tolerance": float(tol),
        "passed": bool(rel <= tol),
    }


def frequencies(nodes: int = 31) -> list[dict]:
    """Clamped-free natural frequencies (base fixed): 3 bending, 1 axial."""
    p = SwabParams(nodes=nodes)
    m = BeamModel(p)
    w2 = scipy.linalg.eigh(m.K_kappa, m.M[1:, 1:], eigvals_only=True)
    w = np.sqrt(np.clip(np.sort(w2), 0, None))
    EI, rhoA, L = p.youngs_modulus * p.inertia, p.density * p.area, p.length
    rows = []
    # bending modes come in (v, w) pairs of equal frequency; axial modes are single
    bend = [(b**2) * np.sqrt(EI / (rhoA * L**4)) for b in BETA_L]
    axial = np.pi / (2 * L) * np.sqrt(p.youngs_modulus / p.density)
    for n, wa in enumerate(bend, 1):
        wm = w[np.argmin(np.abs(w - wa))]
        rows.append(_row(f"bending frequency {n} (rad/s), N={nodes}", wa, wm, 1e-3))
    wm = w[np.argmin(np.abs(w - axial))]
    rows.append(_row(f"axial frequency 1 (rad/s), N={nodes}", axial, wm, 5e-3))
    return rows


def static_deflection(nodes: int = 31, load: float = 0.01) -> list[dict]:
    """Tip deflection under a transverse tip load P: P L^3 / (3 E I)."""
    p = SwabParams(nodes=nodes)
    m = BeamModel(p)
    f = np.zeros(m.nq - 1)
    tip_v = m.dof(nodes - 1, 1) - 1
    f[tip_v] = load
    x = np.linalg.solve(m.K_kappa, f)
    analytic = load * p.length**3 / (3 * p.youngs_modulus * p.inertia)
    return [_row(f"static tip deflection (m), P={load} N", analytic, x[tip_v], 5e-3)]


def energy_matrix_factor(nodes: int = 31) -> list[dict]:
    """U = 1/2 k^T K k versus the paper's k^T Q k: bending counts twice in the paper's Q."""
    p = SwabParams(nodes=nodes)
    m = BeamModel(p)
    Q = paper_energy_matrix(p)
    rng = np.random.default_rng(0)
    k = rng.normal(size=m.nq - 1) * 1e-4
    ax = np.zeros_like(k)
    ax[0::5] = k[0::5]
    be = k - ax
    U = lambda x: 0.5 * x @ m.K_kappa @ x
    return [
        _row("paper k^T Q k / U, axial-only state", 1.0, (ax @ Q @ ax) / U(ax), 1e-12),
        _row("paper k^T Q k / U, bending-only state", 2.0, (be @ Q @ be) / U(be), 1e-12),
    ]


def integrator_vs_ivp(
    nodes: int = 5, t_end: float = 1.0, load: float = 1e-3, rtol: float = 1e-12
) -> list[dict]:
    """Exact propagation against scipy solve_ivp on the contact-free ODE: the swab starts bent by a
    static tip load and vibrates under a different constant tip load (Phi and beta both exercised).

    Reference: DOP853. The system is stiff (axial modes up to ~2e5 rad/s at N = 5) and barely damped,
    so an implicit method must resolve the oscillations anyway (Radau at rtol 1e-10 took 216 s for
    0.1 s); an explicit one needs ~33,000 steps per second for stability, over which its own global
    error at rtol 1e-10 is 4e-7 (measured). At rtol 1e-12 the reference is good to ~5e-9, which is
    what a 1e-8 acceptance needs. The loads are transverse so the axial block stays exactly at rest.
    Without the material damping (stiffness_damping = 0): it makes the top modes decay at up to 1e6 /s,
    which an explicit reference cannot follow (the propagator handles it exactly either way)."""
    p = SwabParams(nodes=nodes, stiffness_damping=0.0)
    m = BeamModel(p)
    A, Bm = continuous_system(m)
    n = m.nq
    tip_v, tip_w = m.dof(nodes - 1, 1), m.dof(nodes - 1, 3)
    f0 = np.zeros(n - 1)
    f0[tip_v - 1], f0[tip_w - 1] = load, -0.5 * load
    z0 = np.zeros(2 * n)
    z0[1:n] = np.linalg.solve(m.K_kappa, f0)
    F = np.zeros(n)
    F[tip_v], F[tip_w] = -0.3 * load, 0.8 * load
    dt = 1e-3
    prop = propagator(p, dt)
    z = z0.copy()
    for _ in range(round(t_end / dt)):
        z = prop.Phi @ z + prop.beta @ F
    bF = Bm @ F
    sol = solve_ivp(
        lambda t, y: A @ y + bF,
        (0.0, t_end),
        z0,
        method="DOP853",
        rtol=rtol,
        atol=rtol * 1e-4 * np.abs(z0).max(),
        t_eval=[t_end],
    )
    ref = sol.y[:, -1]
    rel = np.linalg.norm(z - ref) / np.linalg.norm(ref)
    return [
        _row(
            f"expm vs solve_ivp (DOP853, rtol {rtol:g}) relative state error after {t_end} s, N={nodes}",
            0.0,
            rel,
            1e-8,
            rel=rel,
        )
    ]


def energy_conservation(nodes: int = 31, steps: int = 10_000) -> list[dict]:
    """Zero damping, no force: T + U conserved over ``steps`` exact steps."""
    p = SwabParams(nodes=nodes, damping=0.0, base_friction=0.0, stiffness_damping=0.0)
    m = BeamModel(p)
    prop = propagator(p, 1e-3)
    n = m.nq
    rng = np.random.default_rng(1)
    z = np.zeros(2 * n)
    f = np.zeros(n - 1)
    f[m.dof(nodes - 1, 1) - 1] = 1e-3
    z[1:n] = np.linalg.solve(m.K_kappa, f)
    z[n:] = rng.normal(size=n) * 1e-4
    E = lambda z: 0.5 * z[n:] @ m.M @ z[n:] + 0.5 * z[:n] @ m.K @ z[:n]
    E0 = E(z)
    worst = 0.0
    for _ in range(steps):
        z = prop.Phi @ z
        worst = max(worst, abs(E(z) - E0) / E0)
    return [_row(f"energy drift, no damping, {steps} steps", 0.0, worst, 1e-9, rel=worst)]


def free_insertion(f_a: float = 0.08) -> list[dict]:
    """No contact: the base velocity tends to f_a / alpha_x."""
    p = SwabParams()
    prop = propagator(p, 1e-3)
    n = BeamModel(p).nq
    F = np.zeros(n)
    F[0] = f_a
    z = np.zeros(2 * n)
    for _ in range(1000):
        z = prop.Phi @ z + prop.beta @ F
    return [_row("free insertion base velocity (m/s) at 1 s", f_a / p.base_friction, z[n], 1e-6)]


def wall_push(f_a: float = 0.08, scheme: str = "implicit") -> list[dict]:
    """Tip-first against a flat wall: at rest the total normal force equals f_a; no growing
    oscillation (the force's spread over the last 0.5 s is smaller than over the 0.5 s before)."""
    field = HalfSpaceField(point=(0.02, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    res = simulate(
        [0.0, 0.0, 0.0],
        [0.1, 0.0, 0.0],
        f_a,
        field=field,
        target=None,
        time_limit=2.0,
        contact=ContactParams(scheme=scheme),
        trace_every=0.001,
    )
    tr = res.trace
    fx = -tr.forces[:, :, 0].sum(axis=1)  # normal force on the swab points along -x
    late = fx[tr.t >= 1.5]
    before = fx[(tr.t >= 1.0) & (tr.t < 1.5)]
    rows = [_row("wall push: total normal force at rest / f_a", 1.0, late[-1] / f_a, 1e-2)]
    spread = float(late.max() - late.min())
    grow = spread / max(before.max() - before.min(), 1e-300)
    rows.append(
        {
            "quantity": "wall push: force spread last 0.5 s / previous 0.5 s (or at rounding level)",
            "analytic": 0.0,
            "model": float(grow),
            "rel_error": float(grow),
            "tolerance": 1.0,
            "passed": bool((grow <= 1.0 or spread <= 1e-9 * f_a) and np.isfinite(fx).all()),
        }
    )
    rows.append(
        {
            "quantity": "wall push: force spread over the last 0.5 s (N)",
            "analytic": 0.0,
            "model": spread,
            "rel_error": spread / f_a,
            "tolerance": 1e-6,
            "passed": bool(spread <= 1e-6 * f_a),
        }
    )
    return rows


def _bent_tube_case():
    f = BentTubeField()
    end = f.centreline_end()
    ed = f.exit_direction()
    c = end - 0.01 * ed
    n = -ed
    a0 = np.array([0.0, 1.0, 0.0])
    tgt = EllipseTarget(center=tuple(c), axes=(tuple(a0), tuple(np.cross(n, a0))), semi_axes=(2.5e-3, 2.5e-3))
    return f, tgt, c


def stability(
    cases=None, angles_deg=(-8, -4, 0, 4, 8, 12), time_limit: float = 0.4, f_a: float = 0.2
) -> list[dict]:
    """Implicit contact in the bent tube: no divergence, bounded energy, for each (lambda, dt) case.

    The insertions start 20 mm inside the tube, pushed hard (0.2 N) at a spread of angles, so every
    run is in contact with the wall and the bend within the first 0.1 s. Default cases: every lambda
    in 1-1e5 N/m at dt = 0.1, 0.5, 1 and 2 ms. (Before the contact solve became a full
    complementarity problem -- points that the other contacts push into tissue join the solve --
    runs at dt = 2 ms and lambda >= 6283 N/m reached 1-14 J, and a wider spread of angles failed
    at 1 ms too: a swab bouncing between two walls, one contact at a time.)"""
    if cases is None:
        cases = [
            (lam, dt) for lam in (1.0, 10.0, 100.0, 1e3, 6283.0, 1e4, 1e5) for dt in (1e-4, 5e-4, 1e-3, 2e-3)
        ]
    field, tgt, _c = _bent_tube_case()
    start = np.array([0.02, 0.0, 0.0])
    ends = np.array([start + [0.08, 0.0, 0.08 * np.tan(np.deg2rad(a))] for a in angles_deg])
    starts = np.repeat(start[None], len(ends), axis=0)
    rows = []
    for lam, dt in cases:
        r = simulate_batch(
            starts,
            ends,
            np.full(len(ends), f_a),
            field=field,
            target=tgt,
            contact=ContactParams(stiffness=lam),
            dt=dt,
            time_limit=time_limit,
        )
        ok = bool(np.isfinite(r.max_strain_energy_J).all() and not r.diverged.any())
        contact = bool((r.contact_steps > 0).sum() >= len(ends) - 2)  # (one line runs clear of the wall)
        worst = float(np.nanmax(r.max_strain_energy_J))
        rows.append(
            {
                "quantity": f"stability: max strain energy (J), lambda {lam:g} N/m, dt {dt * 1e3:g} ms, "
                f"{len(angles_deg)} angles (>= {len(angles_deg) - 2} in contact)",
                "analytic": 0.0,
                "model": worst,
                "rel_error": worst,
                "tolerance": 1e-2,
                "passed": bool(ok and contact and worst <= 1e-2),
            }
        )
    return rows


def convergence(f_a: float = 0.08) -> list[dict]:
    """A contact-making insertion in the bent tube: objective from N = 31 to 61 and dt 1 to 0.25 ms."""
    field, tgt, c = _bent_tube_case()
    end = c + np.array([0.0, 0.0, -0.002])
    run = lambda N, dt: simulate(
        [0, 0, 0],
        end,
        f_a,
        field=field,
        target=tgt,
        swab=SwabParams(nodes=N),
        dt=dt,
        record_trace=False,
    )
    base = run(31, 1e-3)
    rows = []
    for label, r in (("N 31 -> 61", run(61, 1e-3)), ("dt 1 -> 0.25 ms", run(31, 2.5e-4))):
        ok = base.reached and r.reached and base.contact_steps > 0
        row = _row(f"convergence of the objective, {label}", base.objective, r.objective, 2e-2)
        row["passed"] = bool(row["passed"] and ok)
        rows.append(row)
    return rows


# -- the mucosa law (issue 18; see tissue.py) ------------------------------------------------------

_MUCOSA = dict(mucosa_modulus=250e3, mucosa_thickness=1e-3)


def _tip_patch(swab: SwabParams | None = None, contact: ContactParams | None = None) -> float:
    """Contact patch of the tip's sample point: 2 r times half the sample spacing."""
    swab = swab or SwabParams()
    sub = (contact or ContactParams()).subdiv
    return 2.0 * swab.radius * 0.5 * swab.element_length / (sub + 1)


def _wall_indent(f_a: float, contact: ContactParams, time_limit: float = 1.5) -> tuple[float, object]:
    """Tip-first against a flat wall at x = 20 mm: the tip sphere's final depth into it, m."""
    field = HalfSpaceField(point=(0.02, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    r = simulate([0.0, 0, 0], [0.1, 0, 0], f_a, field=field, target=None, time_limit=time_limit, contact=contact,
                 record_trace=False)  # fmt: skip
    return r.final_tip[0] + SwabParams().radius - 0.02, r


def _cylinder_depth(f_a: float, c: ContactParams, on_support: bool) -> float:
    """Depth at which the tip's patch (a cylinder on the foundation: width (4/3) sqrt(2 r d), tissue.py)
    holds f_a at rest: (E_m / h) w(d) ds d [+ (E_s / l_s) w(d) ds (d - h)] = f_a."""
    r, h = SwabParams().radius, c.mucosa_thickness
    ds = _tip_patch(contact=c) / (2.0 * r)

    def force(d):
        w = 2.0 * r * contact_width_factor(d, r) * ds
        f = c.mucosa_modulus * w / h * d
        return f + (c.support_modulus * w / c.base_length * (d - h) if on_support else 0.0)

    lo, hi = (h, 2 * h) if on_support else (1e-9, h)
    return float(scipy.optimize.brentq(lambda d: force(d) - f_a, lo, hi, xtol=1e-15))


def mucosa_indentation(f_a: float = 0.05) -> list[dict]:
    """Static indentation of the layer at rest against the foundation formula for a cylinder,
    f_a = (E_m / h) (4/3) sqrt(2 r d) ds d, after several relaxation times."""
    c = ContactParams.preset("mucosa", relaxation_time=0.05, **_MUCOSA)
    want = _cylinder_depth(f_a, c, on_support=False)
    got, r = _wall_indent(f_a, c)
    row = _row(f"mucosa: static indentation at {f_a:g} N (m), E_m 250 kPa, h 1 mm", want, got, 1e-3)
    row["passed"] = bool(row["passed"] and not r.escaped)
    return [row]


def mucosa_support(f_a: float = 1.0) -> list[dict]:
    """Compressed to its thickness the layer stiffens to the support: at rest
    f_a = (E_m / h) w ds d + (E_s / l_s) w ds (d - h), w the cylinder's contact width; no escape at the
    API's largest force."""
    # a layer thinner than the stop (0.9 r), so that the support's segment is there to be verified
    c = ContactParams.preset("mucosa", relaxation_time=0.05, mucosa_modulus=250e3, mucosa_thickness=0.5e-3)
    want = _cylinder_depth(f_a, c, on_support=True)
    got, r = _wall_indent(f_a, c)
    row = _row(f"mucosa: depth at {f_a:g} N on the support (m), h 0.5 mm", want, got, 1e-3)
    row["passed"] = bool(row["passed"] and not r.escaped and want < STOP_FRACTION * SwabParams().radius)
    return [row]


def mucosa_relaxation(u0: float = 0.2e-3, steps: int = 3000, dt: float = 1e-3) -> list[dict]:
    """The layer's exact step (tissue.law_affine / law_update) held at compression u0 after a one-step
    ramp against the analytic standard linear solid: f(t) = k_inf u0 + k_1 u0 (tau / dt)(1 - e^(-dt/tau))
    e^(-(t - dt) / tau) for t >= dt (the step-indentation limit of dt -> 0: u0 (k_inf + k_1 e^(-t/tau)))."""
    tau, phi, kinf = 0.3, 0.5, 500.0
    eps, g, k1r = sls_coefficients(dt, tau, phi)
    k1 = kinf * k1r
    u, e = 0.0, 0.0
    worst = 0.0
    t = np.arange(1, steps + 1) * dt
    exact = kinf * u0 + k1 * u0 * (tau / dt) * (1 - np.exp(-dt / tau)) * np.exp(-(t - dt) / tau)
    for n in range(steps):
        A, c = law_affine(kinf, k1, g, eps, u, e)
        f = A * u0 + c
        worst = max(worst, abs(f - exact[n]) / exact[n])
        u, e = law_update(True, u0, u, e, g, eps, phi, np.exp(-phi * dt / tau))
    return [_row("mucosa: relaxation of the standard linear solid, largest rel. error over 3 s", 0.0, worst, 1e-9,
                 rel=worst)]  # fmt: skip


def mucosa_energy(f_a: float = 1.0) -> list[dict]:
    """A swab pushed into the bent tube and a 1.9 mm slit (narrower than the swab) at the API's largest
    force with the mucosa law: it never stores more strain energy than the push has supplied (the work
    f_a times the grasp's travel), and no point escapes."""
    rows = []
    field, _tgt, _c = _bent_tube_case()
    cases = (("bent tube", field, [0.0, 0, 0], [0.07, 0.0, 0.01]), ("1.9 mm slit", SlitField(1.9e-3),
             [0.002, 0, 0], [0.1 * np.cos(0.14), 0.1 * np.sin(0.14), 0.0]))  # fmt: skip
    for name, fld, start, end in cases:
        r = simulate(start, end, f_a, field=fld, target=None, time_limit=1.5,
                     contact=ContactParams.preset("mucosa"), trace_every=0.001)  # fmt: skip
        axis = (np.asarray(end) - np.asarray(start)) / np.linalg.norm(np.asarray(end) - np.asarray(start))
        travel = float(np.max((r.trace.nodes[:, 0] - r.trace.nodes[0, 0]) @ axis))
        work = f_a * max(travel, 0.0)
        ratio = r.max_strain_energy_J / max(work, 1e-300)
        rows.append({
            "quantity": f"mucosa: max strain energy / push work at {f_a:g} N, {name} (no escape)",
            "analytic": 1.0, "model": float(ratio), "rel_error": float(ratio), "tolerance": 1.0,
            "passed": bool(ratio <= 1.0 and not r.escaped and not r.diverged),
        })  # fmt: skip
    return rows


def mucosa_stability(moduli=(1e4, 1e5, 1e6, 1e7), angles_deg=(-8, 0, 8, 12)) -> list[dict]:
    """The mucosa law inside the implicit contact solve at dt = 1 ms, E_m from 10 kPa to 10 MPa: the
    bent-tube insertions of :func:`stability` (pushed at 1 N) stay bounded, never diverge, never escape."""
    field, tgt, _c = _bent_tube_case()
    start = np.array([0.02, 0.0, 0.0])
    ends = np.array([start + [0.08, 0.0, 0.08 * np.tan(np.deg2rad(a))] for a in angles_deg])
    starts = np.repeat(start[None], len(ends), axis=0)
    rows = []
    for E in moduli:
        r = simulate_batch(starts, ends, np.full(len(ends), 1.0), field=field, target=tgt, time_limit=0.4,
                           contact=ContactParams.preset("mucosa", mucosa_modulus=E))  # fmt: skip
        worst = float(np.nanmax(r.max_strain_energy_J))
        ok = bool(np.isfinite(r.max_strain_energy_J).all() and not r.diverged.any() and not r.escaped.any())
        rows.append({
            "quantity": f"mucosa: stability, max strain energy (J), E_m {E:g} Pa, dt 1 ms, 1 N, "
            f"{len(angles_deg)} angles, no escape",
            "analytic": 0.0, "model": worst, "rel_error": worst, "tolerance": 1e-2,
            "passed": bool(ok and worst <= 1e-2),
        })  # fmt: skip
    return rows


CHECKS = {
    "frequencies": frequencies,
    "static_deflection": static_deflection,
    "energy_matrix_factor": energy_matrix_factor,
    "integrator_vs_ivp": integrator_vs_ivp,
    "energy_conservation": energy_conservation,
    "free_insertion": free_insertion,
    "wall_push": wall_push,
    "stability": stability,
    "convergence": convergence,
    "mucosa_indentation": mucosa_indentation,
    "mucosa_support": mucosa_support,
    "mucosa_relaxation": mucosa_relaxation,
    "mucosa_energy": mucosa_energy,
    "mucosa_stability": mucosa_stability,
}


def run_verification(only: list[str] | None = None, progress=None) -> list[dict]:
    rows = []
    names = [n for n in CHECKS if only is None or n in only]
    for i, name in enumerate(names):
        rows += CHECKS[name]()
        if progress:
            progress((i + 1) / len(names), name)
    return rows
