"""The mucosa law: a viscoelastic layer of finite thickness over a stiff support (issue 18).

The paper's tissue is a stationary spring field, lambda = E_t A / l_t with nothing behind it: too stiff
to let a swab past a real nasal valve, and penetrable without limit once pushed past it. Real swabs
pass real noses by bending and by pressing the mucosa aside, and stop at the cartilage or bone under
it. So, per contact constraint (a sphere of radius r at a sample point of the swab, pressing a depth
``d`` into the tissue surface):

- **Layer**: an elastic (Winkler) foundation of modulus E_m over the layer thickness h. A cylinder of
  radius r pressed a depth d into it touches a strip of half-width b = sqrt(2 r d), and the foundation
  pushes back with (E_m / h) int_{-b}^{b} (d - x^2 / 2r) dx = (E_m / h) (4/3) b d per unit length. Per
  contact point (the length ds of shaft that the sample point stands for) the stiffness is therefore
  k = E_m a / h with the patch a = (4/3) sqrt(2 r d) ds, at most the projected area 2 r ds
  (:func:`contact_width_factor`). The law is made affine over each step by taking the patch at the
  slot's present compression (at least D_MIN, so that a first touch is not free); at rest it is exact.
- **Viscoelastic**: a standard linear solid (Zener): the relaxed spring k_inf = E_m a / h in parallel
  with a Maxwell arm (spring k_1, dashpot k_1 tau), k_1 = k_inf (1 / phi - 1), phi the relaxed
  fraction E_inf / E_0. E_m is the *relaxed* (equilibrium) modulus, so a swab at rest feels E_m and a
  sudden indentation 1 / phi times more. The dashpot's state e (m) is advanced exactly over a step
  with the compression u varying linearly over the step:
      e1 = e0 eps + u1 (1 - g) + u0 (g - eps),   eps = exp(-dt / tau),   g = tau (1 - eps) / dt,
  so the Maxwell force k_1 (u1 - e1) and the whole law are affine in the end-of-step depth:
      f = A u1 + c,   A = k_inf + k_1 g,   c = -k_1 (u0 (g - eps) + e0 eps).
  The force never pulls: f = max(0, ...). Where it would (the swab withdrawing faster than the
  tissue recovers), the contact opens and the layer recovers freely (zero force: e decays with
  tau / phi, u = (1 - phi) e).
- **Support**: compressed beyond h, the layer is bottomed out on cartilage or bone: an extra spring
  k_s = E_s a / l_s (E_s = 2.7 MPa, septal cartilage in compression, Griffin et al. 2015; l_s = the
  paper's l_t, 0.5 mm) acts on d - h. At the largest force the API accepts (1 N) a single point then
  goes 1 N / k_s = 0.02-0.07 mm past h. But a swab's contact forces are not bounded by the push:
  bending a stiff swab through an S-shaped passage takes 10-50 N at single points (measured on the
  CBCT case), and a 3.5 mm layer (septum, valve) lets a sphere sink past its own radius, so that its
  centre, inside the wall, can cross the wall's mid-plane where the distance field turns round.
- **Stop** (both laws, implicit scheme): no point presses deeper than d_stop = 0.9 r (STOP_FRACTION):
  the swab's axis stays in the airway, where the distance field and its normal are those of the wall
  it touches. Past d_stop the wall answers with bone's stiffness, k_b = E_b a / l_b (E_b = 10 GPa,
  l_b = 1 mm: 1e8 N/m for a full patch), so a point goes 0.01 mm past the stop at 1000 N; the support
  starts at min(h, d_stop). A thicker layer (h > d_stop) is thus as soft as its thickness makes it up
  to 0.9 r of compression and then bottoms out: a documented simplification of the layer's steep
  stiffening as it is squeezed out from under the swab (a foundation model has no such limit). The
  paper's law gets the same stop behind its spring (its phantom runs compress 0.02-0.08 mm and never
  reach it, so their results keep their bits; ``ContactParams(wall_stop=False)`` removes it).
  A point that a step's linearisation carried past the stop (a corner it met within the step) is let
  out at STOP_RECOVERY (0.1 m/s): thrown out within one step, the bone's stiffness kicked the swab
  with up to 3e4 N (measured on NasalSeg cases). A point deeper than 2 r (its whole section inside
  the wall; ESCAPE_DEPTH_FRACTION) is flagged ``escaped`` and the run ends there (its statistics up
  to then, the penalty).
- **Corners** (both laws; ``ContactParams.face_memory``): a point pressed deeper than r / 2 whose
  nearest face turns by more than 30 degrees keeps the face it left as a constraint, and a centre
  inside tissue keeps the face it went in by (see _kernels.step_post). The paper's law on the
  phantoms never presses that deep, so its results keep their bits.

The end-of-step law (layer, support, stop) is piecewise affine, convex and increasing in the end-of-step depth, so the
implicit contact solve stays a monotone complementarity problem (solved per segment, see
_contact_solve.solve_law); it is unconditionally stable at dt = 1 ms for any E_m (verified from
10 kPa to 10 MPa, `swabsim verify`).

The internal state moves with the sample point along the wall (a travelling foundation element): a
sliding swab carries the relaxation of the tissue it has pressed. Documented simplification.

Pure functions; the compiled versions used inside the step loop are below (numba).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["LAW_MUCOSA", "LAW_PAPER", "foundation_stiffness", "sls_coefficients", "sls_relaxation"]

LAW_PAPER = 0
LAW_MUCOSA = 1
D_MIN = 0.05e-3  #: m; smallest compression the contact width is taken at


@numba.njit(cache=True)
def contact_width_factor(d, r):
    """Contact width of a cylinder of radius r pressed d into a foundation, (4/3) sqrt(2 r d), over its
    diameter 2 r (at most 1)."""
    return min(1.0, (2.0 / 3.0) * math.sqrt(2.0 * max(d, D_MIN) / r))


def foundation_stiffness(modulus: float, thickness: float, patch: float) -> float:
    """Relaxed stiffness of the layer under one contact point, N/m: E_m a / h."""
    return modulus * patch / thickness


def sls_coefficients(dt: float, tau: float, phi: float) -> tuple[float, float, float]:
    """(eps, g, k1_over_kinf) of the exact step of the standard linear solid."""
    eps = math.exp(-dt / tau)
    g = tau * (1.0 - eps) / dt
    return eps, g, 1.0 / phi - 1.0


def sls_relaxation(t, u0: float, kinf: float, tau: float, phi: float):
    """Analytic force of the standard linear solid held at compression u0 from t = 0 (step
    indentation): f(t) = u0 (k_inf + k_1 exp(-t / tau)). For verification."""
    k1 = kinf * (1.0 / phi - 1.0)
    return u0 * (kinf + k1 * np.exp(-np.asarray(t, float) / tau))


@numba.njit(cache=True)
def law_affine(kinf, k1, g, eps, u0, e0):
    """(A, c) of the layer's end-of-step force f = A u1 + c (before the support and the clamp)."""
    return kinf + k1 * g, -k1 * (u0 * (g - eps) + e0 * eps)


@numba.njit(cache=True)
def law_update(in_contact, u1, u0, e0, g, eps, phi, eps_free):
    """Advance the dashpot state over the step: returns (u, e) at its end. eps_free = exp(-phi dt / tau),
    the free recovery of an open contact."""
    if in_contact:
        u = max(u1, 0.0)
        return u, e0 * eps + u * (1.0 - g) + u0 * (g - eps)
    e = e0 * eps_free
    return (1.0 - phi) * e, e
