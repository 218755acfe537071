"""Exact discrete-time propagation of the linear (LTI) swab system (paper eq. 7-8).

    z = [q, q'],   z' = A z + B F,   A = [[0, I], [-M^-1 K, -M^-1 D]],   B = [[0], [M^-1]]
    z(t + dt) = Phi z(t) + beta F(t)  (F held constant over the step)

Phi = expm(dt A) and beta = int_0^dt expm(tau A) d tau B come from one matrix exponential of the
augmented matrix dt [[A, B], [0, 0]] (the paper's eq. 8 omits dt on B). They are cached in memory and
on disk per (swab parameters, dt), so repeated simulations never recompute them. The exponential is
taken in energy coordinates (see :func:`_compute`), which keeps it accurate despite the stiff axial
modes.

Here F is the generalized force on q (the paper's Pi is the identity in these coordinates; nodal
forces are mapped by the transpose of the kinematic map, see :mod:`.contact`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from ..cache import cache_key, cached_arrays
from .beam import BeamModel, SwabParams

__all__ = ["Propagator", "continuous_system", "propagator"]


def continuous_system(model: BeamModel) -> tuple[np.ndarray, np.ndarray]:
    """(A (2n, 2n), B (2n, n)) of the first-order system."""
    n = model.nq
    Minv = np.linalg.inv(model.M)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -Minv @ model.K
    A[n:, n:] = -Minv @ model.D
    B = np.zeros((2 * n, n))
    B[n:] = Minv
    return A, B


@dataclass(frozen=True)
class Propagator:
    """Phi (2n, 2n) and beta (2n, n) for one (model, dt)."""

    dt: float
    Phi: np.ndarray
    beta: np.ndarray


#: shift (rad/s) that makes K + w0^2 M positive definite for the energy coordinates (the base
#: translation has no stiffness); well below the first bending frequency (169 rad/s)
ENERGY_SHIFT = 10.0


def _compute(model: BeamModel, dt: float) -> dict[str, np.ndarray]:
    """Phi, beta in energy coordinates y = T z, T = diag(S, C) with S^T S = K + w0^2 M, C^T C = M.

    There the undamped generator is nearly skew-symmetric (exactly so for w0 = 0), so the matrix
    exponential is well conditioned. In the raw coordinates positions, velocities and forces differ
    in scale by up to omega_max ~ 1e6 and expm loses accuracy. Measured at N = 31, zero damping, over
    10,000 steps: energy drift 1.5e-7 raw, 6.4e-9 with matrix balancing, 5.1e-10 in energy coordinates (2.2e-10 when measured again on 2026-12-14);
    propagation over 1 s with dt = 10 ms vs 1 ms (N = 5): 2e-7 raw, 6e-11 balanced, 3e-12 here."""
    A, B = continuous_system(model)
    n2, n = B.shape
    C = np.linalg.cholesky(model.M).T
    S = np.linalg.cholesky(model.K + ENERGY_SHIFT**2 * model.M).T
    T = scipy.linalg.block_diag(S, C)
    At = T @ np.linalg.solve(T.T, A.T).T  # T A T^-1
    aug = np.zeros((n2 + n, n2 + n))
    aug[:n2, :n2] = dt * At
    aug[:n2, n2:] = dt * (T @ B)
    E = scipy.linalg.expm(aug)
    Phi = np.linalg.solve(T, E[:n2, :n2] @ T)
    beta = np.linalg.solve(T, E[:n2, n2:])
    return {"Phi": Phi, "beta": beta}


def _compute_deterministic(model: BeamModel, dt: float) -> dict[str, np.ndarray]:
    # one BLAS thread: threaded LAPACK/BLAS round differently with the thread count, and a Dask worker
    # (one thread) and a CLI process (all cores) must compute the same propagators to the last bit
    with threadpool_limits(limits=1, user_api="blas"):
        return _compute(model, dt)


@functools.lru_cache(maxsize=64)
def _propagator(params: SwabParams, dt: float) -> Propagator:
    model = BeamModel(params)
    key = cache_key({"v": 4, "swab": params.key(), "dt": float(dt)})
    arrays = cached_arrays("propagators", key, lambda: _compute_deterministic(model, dt))
    Phi, beta = arrays["Phi"], arrays["beta"]
    Phi.setflags(write=False)
    beta.setflags(write=False)
    return Propagator(float(dt), Phi, beta)


def propagator(params: SwabParams, dt: float) -> Propagator:
    """Cached Phi, beta for these swab parameters and step (dt in s, > 0)."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be finite and > 0, got {dt}")
    return _propagator(params, float(dt))
