"""Exact discrete-time propagation of the linear (LTI) swab system (paper eq. 7-8).

    z = [q, q'],   z' = A z + B F,   A = [[0, I], [-M^-1 K, -M^-1 D]],   B = [[0], [M^-1]]
    z(t + dt) = Phi z(t) + beta F(t)  (F held constant over the step)

Phi = expm(dt A) and beta = int_0^dt expm(tau A) d tau B come from one matrix exponential of the
augmented matrix dt [[A, B], [0, 0]] (the paper's eq. 8 omits dt on B). They are cached in memory and
on disk per (swab parameters, dt), so repeated simulations never recompute them. The augmented
matrix is balanced (scipy.linalg.matrix_balance) before the exponential.

Here F is the generalized force on q (the paper's Pi is the identity in these coordinates; nodal
forces are mapped by the transpose of the kinematic map, see :mod:`.contact`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..cache import cache_key, cached_arrays
from .beam import BeamModel, SwabParams

__all__ = ["Propagator", "propagator", "continuous_system"]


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


def _compute(model: BeamModel, dt: float) -> dict[str, np.ndarray]:
    A, B = continuous_system(model)
    n2, n = B.shape
    aug = np.zeros((n2 + n, n2 + n))
    aug[:n2, :n2] = dt * A
    aug[:n2, n2:] = dt * B
    # Balance first (a diagonal similarity): positions, velocities and forces differ in scale by up to
    # omega_max ~ 1e5-1e6, and unbalanced, expm loses ~1e-7 relative accuracy (measured: propagation
    # over 1 s with dt = 10 ms vs 1 ms disagreed by 2e-7 unbalanced, 6e-11 balanced).
    Ab, (scale, _) = scipy.linalg.matrix_balance(aug, permute=False, separate=True)
    E = scale[:, None] * scipy.linalg.expm(Ab) / scale[None, :]
    return {"Phi": E[:n2, :n2].copy(), "beta": E[:n2, n2:].copy()}


@functools.lru_cache(maxsize=64)
def _propagator(params: SwabParams, dt: float) -> Propagator:
    model = BeamModel(params)
    key = cache_key({"v": 2, "swab": params.key(), "dt": float(dt)})
    arrays = cached_arrays("propagators", key, lambda: _compute(model, dt))
    Phi, beta = arrays["Phi"], arrays["beta"]
    Phi.setflags(write=False)
    beta.setflags(write=False)
    return Propagator(float(dt), Phi, beta)


def propagator(params: SwabParams, dt: float) -> Propagator:
    """Cached Phi, beta for these swab parameters and step (dt in s, > 0)."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be finite and > 0, got {dt}")
    return _propagator(params, float(dt))
