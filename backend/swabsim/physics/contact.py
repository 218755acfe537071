"""Contact between the swab and the tissue force field (paper eq. 9-11), batched.

Restitution: F_R = lambda * depth * n at each contact sample point (a sphere of radius r around the
centreline), with lambda = E_t A / l_t in N/m (the paper prints E_t / A * l_t; with A = pi r^2 this
is 1e6 * 3.14e-6 / 5e-4 = 6283 N/m). Coulomb friction of magnitude mu |F_R| opposes the tangential
velocity.

Two schemes:

``explicit`` (the paper's): forces from the state at t, held over the step. Only marginally stable
at dt = 1 ms for stiff tissue (the normal spring against the swab's stiff axial modes).

``implicit`` (default): the normal forces are solved so that they equal lambda times the penetration
at the END of the step, predicted linearly through the precomputed step response
(W = G beta_q G^T: displacement of the sample points per unit point force held over dt). For the
active points a: (I + lambda C) f = lambda d_pred with C_kl = n_k . W_kl n_l, solved as a small
complementarity problem (active set, f >= 0). Friction uses the predicted end-of-step tangential
velocity and is capped at |v_t| / c_kk (c_kk = t . V_kk t, the velocity response per unit force), so
it can remove, but never reverse, a tangential velocity within a step. The normal forces are then
re-solved with the friction force included in the prediction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["ContactParams", "ContactStep", "solve_contact"]


@dataclass(frozen=True)
class ContactParams:
    """Tissue contact law. SI units."""

    tissue_modulus: float = 1e6  #: E_t, Pa
    base_length: float = 5e-4  #: l_t, m
    friction: float = 0.213  #: Coulomb mu
    scheme: Literal["implicit", "explicit"] = "implicit"
    stiffness: float | None = None  #: lambda override, N/m (default E_t A / l_t)
    subdiv: int = 1  #: contact sample points inside each element (besides the nodes)

    def __post_init__(self):
        if self.scheme not in ("implicit", "explicit"):
            raise ValueError(f"contact_scheme: must be 'implicit' or 'explicit', got {self.scheme!r}")
        for name in ("tissue_modulus", "base_length"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        if not (np.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"friction: must be finite and >= 0, got {self.friction}")
        if self.stiffness is not None and not (np.isfinite(self.stiffness) and self.stiffness > 0):
            raise ValueError(f"stiffness: must be finite and > 0, got {self.stiffness}")
        if int(self.subdiv) != self.subdiv or not 0 <= self.subdiv <= 8:
            raise ValueError(f"subdiv: must be an integer in [0, 8], got {self.subdiv}")

    def spring(self, swab_area: float) -> float:
        """lambda, N/m."""
        if self.stiffness is not None:
            return float(self.stiffness)
        return self.tissue_modulus * swab_area / self.base_length


@dataclass
class ContactStep:
    """Forces of one step for the rows that have candidate contacts.

    rows (Bc,) indices into the batch; idx (Bc, m) sample-point indices (padded); valid (Bc, m);
    force (Bc, m, 3) total point force in the local (i, j, k) frame; normal_force (Bc, m) >= 0."""

    rows: np.ndarray
    idx: np.ndarray
    valid: np.ndarray
    force: np.ndarray
    normal_force: np.ndarray


def _gather_blocks(W4: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """W4 (P, 3, P, 3), idx (Bc, m) -> (Bc, m, m, 3, 3) blocks W[idx_k, :, idx_l, :]."""
    return W4[idx[:, :, None], :, idx[:, None, :], :]


def _solve_normal(C: np.ndarray, rhs: np.ndarray, valid: np.ndarray, lam: float) -> np.ndarray:
    """min-norm active-set solution of (I + lam C) f = lam rhs, f >= 0, on the valid entries."""
    Bc, m = rhs.shape
    active = valid & (rhs > 0)
    eye = np.eye(m)
    f = np.zeros((Bc, m))
    for _ in range(m + 1):
        A = np.where(active[:, :, None] & active[:, None, :], lam * C, 0.0) + eye
        b = np.where(active, lam * rhs, 0.0)
        f = np.linalg.solve(A, b[..., None])[..., 0]
        neg = active & (f < 0.0)
        if not neg.any():
            break
        active &= ~neg
    return np.where(active, np.maximum(f, 0.0), 0.0)


def solve_contact(
    scheme: str,
    lam: float,
    mu: float,
    depth: np.ndarray,
    normal: np.ndarray,
    dpos_free: np.ndarray | None,
    vel_now: np.ndarray,
    vel_free: np.ndarray | None,
    W4: np.ndarray,
    V4: np.ndarray,
    rows: np.ndarray,
    cand: np.ndarray,
) -> ContactStep:
    """Contact forces for the rows with candidate points.

    depth (Bc, P): current penetration r - distance; normal (Bc, P, 3) local outward normals;
    dpos_free (Bc, P, 3): free (no-contact) displacement of the points over the step (implicit only);
    vel_now / vel_free (Bc, P, 3): point velocities now / at the end of a free step (local frame);
    W4, V4 (P, 3, P, 3): displacement / velocity response per unit point force held over dt;
    cand (Bc, P) bool: candidate points (at least one per row)."""
    Bc, P = depth.shape
    m = int(cand.sum(axis=1).max())
    # padded index lists: candidates first (stable order), padding repeats index 0 and is masked
    order = np.argsort(~cand, axis=1, kind="stable")[:, :m]
    valid = np.take_along_axis(cand, order, axis=1)
    idx = np.where(valid, order, 0)
    take = lambda a: np.take_along_axis(a, idx[..., None], axis=1) if a.ndim == 3 else np.take_along_axis(a, idx, axis=1)  # noqa: E731
    n = take(normal) * valid[..., None]
    d = np.where(valid, take(depth), 0.0)

    if scheme == "explicit":
        fn = np.where(valid, lam * np.maximum(d, 0.0), 0.0)
        v = take(vel_now)
        vt = v - (v * n).sum(-1, keepdims=True) * n
        speed = np.linalg.norm(vt, axis=-1)
        tdir = np.where(speed[..., None] > 1e-12, vt / np.maximum(speed, 1e-300)[..., None], 0.0)
        force = fn[..., None] * n - (mu * fn)[..., None] * tdir
        return ContactStep(rows, idx, valid, force * valid[..., None], fn)

    Wb = _gather_blocks(W4, idx)  # (Bc, m, m, 3, 3)
    C = np.einsum("bkc,bklcd,bld->bkl", n, Wb, n)
    d_pred = d - (take(dpos_free) * n).sum(-1)
    fn = _solve_normal(C, d_pred, valid, lam)
    ff = np.zeros_like(n)
    if mu > 0 and (fn > 0).any():
        Vb = _gather_blocks(V4, idx)
        v_end = take(vel_free) + np.einsum("bklcd,bl,bld->bkc", Vb, fn, n)
        vt = v_end - (v_end * n).sum(-1, keepdims=True) * n
        speed = np.linalg.norm(vt, axis=-1)
        moving = (speed > 1e-12) & (fn > 0)
        tdir = np.where(moving[..., None], vt / np.maximum(speed, 1e-300)[..., None], 0.0)
        diag = Vb[:, np.arange(m), np.arange(m)]  # (Bc, m, 3, 3)
        ckk = np.einsum("bkc,bkcd,bkd->bk", tdir, diag, tdir)
        cap = np.where(ckk > 0, speed / np.maximum(ckk, 1e-300), np.inf)
        fmag = np.where(moving, np.minimum(mu * fn, cap), 0.0)
        ff = -fmag[..., None] * tdir
        # re-solve the normal forces with friction's displacement included in the prediction
        d_pred2 = d_pred - np.einsum("bkc,bklcd,bld->bk", n, Wb, ff)
        fn = _solve_normal(C, d_pred2, valid, lam)
        fmag2 = np.linalg.norm(ff, axis=-1)
        scale = np.where(fmag2 > mu * fn, mu * fn / np.maximum(fmag2, 1e-300), 1.0)
        ff = ff * scale[..., None]
    force = fn[..., None] * n + ff
    return ContactStep(rows, idx, valid, force * valid[..., None], fn)
