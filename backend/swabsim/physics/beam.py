"""Euler-Bernoulli swab beam: FEM assembly (pure functions on arrays) and the assembled model.

Coordinates (the paper's, eq. 4-7). Nodes 1..N at x_i = (i-1) l, l = L/(N-1); node 1 is clamped to the
grasp. Per node the DOFs are (s, v, phi = dv/dx, w, theta = dw/dx): s is the axial stretch displacement
(linear shape functions), v and w the transverse displacements (Hermite cubics). The generalized
coordinates are q = [x0, kappa] with x0 the grasp (base) position along the insertion axis and
kappa = (s, v, phi, w, theta) of nodes 2..N, so n_q = 1 + 5 (N - 1).

Equations of motion, derived from the kinetic energy T = 1/2 rho A int (x0' + s')^2 + v'^2 + w'^2 dx,
the strain energy U = 1/2 E int A s_x^2 + I v_xx^2 + I w_xx^2 dx and the dissipation of the
deformation rates, give the symmetric system

    M q'' + D q' + K q = F,         F = [f_a + sum_i f_i . i, generalized contact forces on kappa].

How this relates to the paper (eq. 5-7), and where it deviates (correct physics):
- A = pi r^2 and I = pi r^4 / 4 for a solid circular section (the paper prints pi r^2 / 2 and pi r^3 / 3).
- M: the paper's first row carries only rho A l / 2 (a half element) on x0, with -Omega coupling in
  the kappa rows, which makes its M non-symmetric. Here the x0 row is the total axial momentum
  balance: M_00 = rho A L (+ grasp mass), M_0s = rho A int N_s dx = -Omega^T (the paper's Omega
  appears identically in the kappa rows). The beam rows are the paper's M-bar.
- D: D-bar = alpha int N^T N dx (the mass matrix with rho A -> alpha, i.e. "unit density" times
  alpha), acting on the deformation rates; the base has alpha_x x0' (eq. 6). The paper's +alpha s'
  on the right of eq. 1-3 is a sign typo (it would pump energy in), and its l alpha / 6 x0-s coupling
  is dropped: rigid translation is resisted by alpha_x only, so free insertion tends exactly to
  x0' = f_a / alpha_x.
- Material damping (not in the paper): beta_K K on the deformation rates (Kelvin-Voigt, Rayleigh
  stiffness-proportional), beta_K = 5e-5 s by default (SwabParams.stiffness_damping; 0 gives the
  paper's damping exactly). Damping ratio beta_K omega / 2: 0.0043 at the first bending mode
  (170 rad/s; a loss factor of 0.009, polystyrene's is about 0.01-0.03), critical for modes above
  40,000 rad/s, which a 1 ms step cannot resolve. Without it, contact forces held over a step pump
  those barely damped (alpha gives them damping ratios below 1e-5) modes: a swab jammed at the valve of
  the real CBCT airway at 0.08 N gained 2e-2 J, 17x the work of the push, and was thrown out of the
  nose; with 1e-5 s or more it stays jammed storing 7e-6 J (measured). The verification runs that
  compare with undamped analytic results set it to 0.
- K: K-bar is the paper's Lambda-bar; its -AE/l entry in the x0 row is the grasp reaction of its
  Newton-form base equation, which in the Lagrangian form is carried by M_0s instead.
- U = 1/2 kappa^T K kappa. The paper's eq. 13 Q has a factor 1/2 in Q_s but not in Q_v, Q_w, so
  kappa^T Q kappa = U_axial + 2 (U_v + U_w); see :func:`paper_energy_matrix` (tested).
- Length conservation u = s - h_v - h_w uses h = 1/2 int (dv/dx)^2 (the paper omits the 1/2;
  1/2 is the geometric foreshortening of an inextensible fibre). It enters the node positions only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .. import engine_defaults as D

__all__ = ["BeamModel", "SwabParams", "hermite", "hermite_d", "paper_energy_matrix"]

DOF_PER_NODE = 5
S, V, PHI, W, THETA = range(5)


@dataclass(frozen=True)
class SwabParams:
    """Swab shaft (polystyrene) and grasp. SI units."""

    length: float = D.LENGTH  #: free length L, m
    radius: float = D.RADIUS  #: shaft radius r, m
    youngs_modulus: float = D.YOUNGS_MODULUS  #: E, Pa
    density: float = 640.0  #: rho, kg/m^3
    damping: float = 1e-2  #: alpha, N s/m^2 (per unit length, on deformation rates)
    base_friction: float = 0.8  #: alpha_x, N s/m
    grasp_mass: float = 0.0  #: extra mass moving with the grasp, kg
    stiffness_damping: float = 5e-5  #: beta_K, s: material (Kelvin-Voigt) damping beta_K K (not in the paper)
    nodes: int = D.NODES  #: FEM nodes N (>= 5)

    def __post_init__(self):
        if int(self.nodes) != self.nodes or self.nodes < 5:
            raise ValueError(f"nodes: must be an integer >= 5, got {self.nodes}")
        for name in ("length", "radius", "youngs_modulus", "density"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        for name in ("damping", "base_friction", "grasp_mass", "stiffness_damping"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")

    @property
    def area(self) -> float:
        return np.pi * self.radius**2

    @property
    def inertia(self) -> float:
        return np.pi * self.radius**4 / 4.0

    @property
    def element_length(self) -> float:
        return self.length / (self.nodes - 1)

    def key(self) -> dict:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


def hermite(xi: np.ndarray, l: float) -> np.ndarray:
    """Hermite cubic shape functions at local x in [0, l]: (len(xi), 4) for (v_a, phi_a, v_b, phi_b)."""
    t = np.asarray(xi, dtype=float) / l
    return np.stack(
        [1 - 3 * t**2 + 2 * t**3, l * (t - 2 * t**2 + t**3), 3 * t**2 - 2 * t**3, l * (-(t**2) + t**3)],
        axis=-1,
    )


def hermite_d(xi: np.ndarray, l: float) -> np.ndarray:
    """d/dx of :func:`hermite`: (len(xi), 4)."""
    t = np.asarray(xi, dtype=float) / l
    return np.stack(
        [(-6 * t + 6 * t**2) / l, 1 - 4 * t + 3 * t**2, (6 * t - 6 * t**2) / l, -2 * t + 3 * t**2], axis=-1
    )


def _bending_k(l: float) -> np.ndarray:
    return (
        np.array(
            [
                [12, 6 * l, -12, 6 * l],
                [6 * l, 4 * l**2, -6 * l, 2 * l**2],
                [-12, -6 * l, 12, -6 * l],
                [6 * l, 2 * l**2, -6 * l, 4 * l**2],
            ]
        )
        / l**3
    )


def _bending_m(l: float) -> np.ndarray:
    return (
        l
        / 420.0
        * np.array(
            [
                [156, 22 * l, 54, -13 * l],
                [22 * l, 4 * l**2, 13 * l, -3 * l**2],
                [54, 13 * l, 156, -22 * l],
                [-13 * l, -3 * l**2, -22 * l, 4 * l**2],
            ]
        )
    )


def _assemble_full(n_nodes: int, l: float, ax_k: float, ax_m: float, bend_k: float, bend_m: float) -> tuple:
    """Assemble K and M over all nodes (5 DOFs each) with per-unit-length coefficients."""
    n = DOF_PER_NODE * n_nodes
    K = np.zeros((n, n))
    Mm = np.zeros((n, n))
    ka = ax_k / l * np.array([[1.0, -1.0], [-1.0, 1.0]])
    ma = ax_m * l / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
    kb = bend_k * _bending_k(l)
    mb = bend_m * _bending_m(l)
    for e in range(n_nodes - 1):
        a, b = DOF_PER_NODE * e, DOF_PER_NODE * (e + 1)
        s_idx = [a + S, b + S]
        K[np.ix_(s_idx, s_idx)] += ka
        Mm[np.ix_(s_idx, s_idx)] += ma
        for d0, d1 in ((V, PHI), (W, THETA)):
            idx = [a + d0, a + d1, b + d0, b + d1]
            K[np.ix_(idx, idx)] += kb
            Mm[np.ix_(idx, idx)] += mb
    return K, Mm


def paper_energy_matrix(p: SwabParams) -> np.ndarray:
    """The paper's assembled Q (eq. 13) on kappa (clamped node removed), for comparison only."""
    l = p.element_length
    EA, EI = p.youngs_modulus * p.area, p.youngs_modulus * p.inertia
    n = DOF_PER_NODE * p.nodes
    Q = np.zeros((n, n))
    qs = EA / (2 * l) * np.array([[1.0, -1.0], [-1.0, 1.0]])
    qb = EI * _bending_k(l)
    for e in range(p.nodes - 1):
        a, b = DOF_PER_NODE * e, DOF_PER_NODE * (e + 1)
        Q[np.ix_([a + S, b + S], [a + S, b + S])] += qs
        for d0, d1 in ((V, PHI), (W, THETA)):
            idx = [a + d0, a + d1, b + d0, b + d1]
            Q[np.ix_(idx, idx)] += qb
    return Q[DOF_PER_NODE:, DOF_PER_NODE:]


@dataclass(frozen=True)
class BeamModel:
    """Assembled matrices of the swab with a translating base. Built once; immutable.

    Matrices are over q = [x0, kappa] (n_q = 1 + 5 (N-1)). ``K_kappa`` is the strain-energy matrix
    (U = 1/2 kappa^T K_kappa kappa). ``sample_x`` are the contact sample points along the
    centreline (nodes plus ``subdiv`` points inside each element), with the kinematic maps
    ``G`` (P, 3, n_q) from q to the points' local (i, j, k) displacement and the foreshortening map.
    """

    params: SwabParams
    subdiv: int = 1
    M: np.ndarray = field(init=False, repr=False)
    D: np.ndarray = field(init=False, repr=False)
    K: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        p = self.params
        N, l = p.nodes, p.element_length
        rhoA, EA, EI = p.density * p.area, p.youngs_modulus * p.area, p.youngs_modulus * p.inertia
        Kf, Mf = _assemble_full(N, l, EA, rhoA, EI, rhoA)
        _, Df = _assemble_full(N, l, 0.0, p.damping, 0.0, p.damping)
        nk = DOF_PER_NODE * (N - 1)
        nq = 1 + nk
        keep = slice(DOF_PER_NODE, None)  # drop the clamped node's DOFs
        M = np.zeros((nq, nq))
        D = np.zeros((nq, nq))
        K = np.zeros((nq, nq))
        M[1:, 1:] = Mf[keep, keep]
        D[1:, 1:] = Df[keep, keep]
        K[1:, 1:] = Kf[keep, keep]
        # base row: total mass, and coupling rho A int N_s dx to every s DOF (tip gets half)
        M[0, 0] = rhoA * p.length + p.grasp_mass
        s_dofs = 1 + DOF_PER_NODE * np.arange(N - 1) + S
        coupling = np.full(N - 1, rhoA * l)
        coupling[-1] = rhoA * l / 2.0
        M[0, s_dofs] = coupling
        M[s_dofs, 0] = coupling
        D[1:, 1:] += p.stiffness_damping * K[1:, 1:]
        D[0, 0] = p.base_friction
        for name, val in (("M", M), ("D", D), ("K", K)):
            val.setflags(write=False)
            object.__setattr__(self, name, val)

    # -- sizes ---------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.params.nodes

    @property
    def nq(self) -> int:
        return self.M.shape[0]

    @property
    def K_kappa(self) -> np.ndarray:
        return self.K[1:, 1:]

    def dof(self, node: int, which: int) -> int:
        """Index in q of DOF ``which`` (S, V, PHI, W, THETA) of node ``node`` (0-based, >= 1)."""
        if node < 1:
            raise ValueError("node 0 is clamped to the grasp")
        return 1 + DOF_PER_NODE * (node - 1) + which

    # -- contact sample points -------------------------------------------------------------------
    @cached_property
    def sample_elements(self) -> tuple[np.ndarray, np.ndarray]:
        """(element index (P,), local coordinate in [0, l] (P,)) of the contact sample points,
        ordered from the grasp to the tip; the last point is the tip node."""
        N, l = self.n_nodes, self.params.element_length
        elems, locs = [], []
        for e in range(N - 1):
            for k in range(self.subdiv + 1):
                elems.append(e)
                locs.append(l * k / (self.subdiv + 1))
        elems.append(N - 2)
        locs.append(l)
        return np.asarray(elems), np.asarray(locs)

    @cached_property
    def sample_x(self) -> np.ndarray:
        e, xi = self.sample_elements
        return e * self.params.element_length + xi

    @cached_property
    def node_sample_index(self) -> np.ndarray:
        """Index of each node (0..N-1) among the sample points."""
        return np.arange(self.n_nodes) * (self.subdiv + 1)

    def _element_dofs(self, e: int) -> tuple[list, list, list]:
        """q-indices (or -1 for clamped) of (s_a, s_b), (v_a, phi_a, v_b, phi_b), (w...) of element e."""

        def idx(node, which):
            return -1 if node == 0 else self.dof(node, which)

        a, b = e, e + 1
        return (
            [idx(a, S), idx(b, S)],
            [idx(a, V), idx(a, PHI), idx(b, V), idx(b, PHI)],
            [idx(a, W), idx(a, THETA), idx(b, W), idx(b, THETA)],
        )

    @cached_property
    def G(self) -> np.ndarray:
        """(P, 3, n_q): local displacement (along i, j, k) of each sample point per unit q.
        Linear part of the kinematics; its transpose maps point forces to generalized forces."""
        elems, locs = self.sample_elements
        l = self.params.element_length
        P = len(elems)
        G = np.zeros((P, 3, self.nq))
        for p, (e, xi) in enumerate(zip(elems, locs)):
            s_idx, v_idx, w_idx = self._element_dofs(int(e))
            G[p, 0, 0] = 1.0  # base translation
            ns = np.array([1 - xi / l, xi / l])
            h = hermite(np.array([xi]), l)[0]
            for j, c in zip(s_idx, ns):
                if j >= 0:
                    G[p, 0, j] += c
            for j, c in zip(v_idx, h):
                if j >= 0:
                    G[p, 1, j] += c
            for j, c in zip(w_idx, h):
                if j >= 0:
                    G[p, 2, j] += c
        G.setflags(write=False)
        return G

    @cached_property
    def slope_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Sv (Qg, n_q), Sw (Qg, n_q), Wq (P, Qg)): slopes dv/dx, dw/dx at Gauss points and the
        weights that integrate h(x_p) = 1/2 int_0^{x_p} (v_x^2 + w_x^2) dx exactly (3-point Gauss
        on each full element before the point and on the partial element up to it)."""
        gx, gw = np.polynomial.legendre.leggauss(3)
        elems, locs = self.sample_elements
        l = self.params.element_length
        rows_v, rows_w = [], []
        cache: dict[tuple[int, float], int] = {}

        def interval(e: int, b: float) -> list[tuple[int, float]]:
            """Gauss rows for int_0^b over element e -> list of (row index, weight)."""
            out = []
            for x, w in zip(gx, gw):
                xi = 0.5 * b * (x + 1.0)
                key = (e, round(xi, 15))
                if key not in cache:
                    _s_idx, v_idx, w_idx = self._element_dofs(e)
                    d = hermite_d(np.array([xi]), l)[0]
                    rv = np.zeros(self.nq)
                    rw = np.zeros(self.nq)
                    for j, c in zip(v_idx, d):
                        if j >= 0:
                            rv[j] += c
                    for j, c in zip(w_idx, d):
                        if j >= 0:
                            rw[j] += c
                    cache[key] = len(rows_v)
                    rows_v.append(rv)
                    rows_w.append(rw)
                out.append((cache[key], 0.5 * b * w))
            return out

        per_point = []
        for e, xi in zip(elems, locs):
            terms = []
            for e2 in range(int(e)):
                terms += interval(e2, l)
            if xi > 0:
                terms += interval(int(e), float(xi))
            per_point.append(terms)
        Wq = np.zeros((len(elems), len(rows_v)))
        for p, terms in enumerate(per_point):
            for r, w in terms:
                Wq[p, r] += 0.5 * w
        return np.asarray(rows_v), np.asarray(rows_w), Wq

    def foreshortening(self, q: np.ndarray) -> np.ndarray:
        """q (B, n_q) -> h (B, P): axial shortening of each sample point, m."""
        Sv, Sw, Wq = self.slope_maps
        sv = q @ Sv.T
        sw = q @ Sw.T
        return (sv * sv + sw * sw) @ Wq.T

    def strain_energy(self, q: np.ndarray) -> np.ndarray:
        """q (B, n_q) -> U (B,), J."""
        k = q[:, 1:]
        return 0.5 * np.einsum("bi,ij,bj->b", k, self.K_kappa, k)
