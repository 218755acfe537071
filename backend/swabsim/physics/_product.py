"""The free step's product z <- Phi z for a batch of states, row-independent by construction.

Single and batched runs must give a row the same bits (contact dynamics grow a last-bit difference
into a different arrival step), so a row's result must not depend on the batch. BLAS does not
promise that: its rounding depends on the product's shape and on the machine's kernels. Here every
output element of every row is summed in one fixed order,

    y_i = (...((0 + M_i0 x_0) + M_i1 x_1) + ...) + M_i,n-1 x_n-1,

each product and each sum rounded on its own, whatever the batch, the row's position in it, the
kernel (row or column form, below) and the CPU's SIMD width: the vector lanes run over independent
outputs (rows of the batch, or output elements), never over the terms of one sum. The kernels are
compiled without fastmath, so LLVM may neither reassociate nor contract: numba sets LLVM's
``contract`` flag only with ``fastmath`` (``numba/core/cpu_options.py``), and llvmlite's target machine
keeps LLVM's default fusion mode (``FPOpFusion::Standard``: only ``llvm.fmuladd`` intrinsics, which
numba does not emit, may become FMAs); tests/physics/test_product.py checks the machine code for
FMA instructions. A term whose matrix entry is exactly zero adds +-0 to a sum that is never -0 (it
starts at +0), so zero padding and skipped zero blocks do not change a bit either: the result is the
plain sequential dense product, bit for bit, on every machine.

Structure. In the DOF order of beam.py (q = [x0, (s, v, phi, w, theta) per node], z = [q, q']) the
axial (x0, s), v (v, phi) and w (w, theta) planes do not couple: Phi is block diagonal over them
(checked entry by entry: the off-plane entries are exactly zero), and the v and w blocks are the
same matrix (equal mass, stiffness and damping; the computed Phi's two blocks agree to 1.4e-11 of a
row's 1-norm, and the product uses their mean for both). At N = 31 that is 62^2 + 2 x 120^2 =
32,644 multiply-adds per row instead of 302^2 = 91,204: 64 % fewer. The v and w planes of all rows
share one product over 2 B columns.

Two kernels, the same sums:
- column form (24 rows and more): alive rows are gathered, transposed, into (n, C) buffers (the batch is the
  inner, vectorised dimension), and 4 x 4 tiles of (output rows x terms) stream over the columns;
- row form (fewer rows): the output elements of one row are the vectorised dimension; the v and w
  planes of the row share the loads of the matrix.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

from .beam import DOF_PER_NODE, PHI, THETA, S, V, W

__all__ = [
    "CHUNK_ROWS",
    "Planes",
    "dense_sequential",
    "macs",
    "matmul_sequential",
    "plane_indices",
    "planes",
    "product",
]

log = logging.getLogger(__name__)

#: output rows per tile, and terms per pass; the blocks are zero-padded to a multiple of it
TILE = 4
#: fewer alive rows than this use the row form (tuning only: both forms give the same bits). Measured
#: here: the row form 3.4-3.9 us a row at 4-23 rows (4.5-6 for 1-2); the column form 7.2 at 8 rows,
#: 5.6 at 12, 3.9-4.1 at 24, 3.5-3.7 at 32-256 (BLAS, dense: 7.0 at 8 rows, 4.5-4.9 at 32-256)
ROW_FORM_BELOW = 24
#: rows gathered per column product (tuning only): 32 rows are 64 v/w columns; their buffers and
#: the bending block (115 kB) stay in L2
CHUNK_ROWS = 32
#: the v and w blocks of the computed Phi may differ by rounding (relative to a row's 1-norm)
SAME_BLOCK_RTOL = 1e-9


class Planes(NamedTuple):
    """Phi as its decoupled planes. Index arrays into the state z (2 n_q,); matrices zero-padded to
    multiples of TILE (rows and columns), each also transposed for the row form.

    ax (na,): axial entries of z; bv, bw (nb,): v-plane and w-plane entries, corresponding element
    by element (v <-> w, phi <-> theta; positions then velocities). A (ma, na_p) = Phi[ax][:, ax],
    AT = A.T; Bm (mb, nb_p) = the v/w block, BmT = Bm.T. With planes that do not decouple, ax holds
    every entry, A is all of Phi and nb = 0."""

    ax: np.ndarray
    bv: np.ndarray
    bw: np.ndarray
    A: np.ndarray
    AT: np.ndarray
    Bm: np.ndarray
    BmT: np.ndarray


def _pad(M: np.ndarray) -> np.ndarray:
    m, n = M.shape
    out = np.zeros((-(-m // TILE) * TILE, -(-n // TILE) * TILE))
    out[:m, :n] = M
    return out


def _pack(ax, bv, bw, A, Bm) -> Planes:
    A, Bm = _pad(A), _pad(Bm)
    return Planes(
        np.ascontiguousarray(ax, np.int64),
        np.ascontiguousarray(bv, np.int64),
        np.ascontiguousarray(bw, np.int64),
        A,
        np.ascontiguousarray(A.T),
        Bm,
        np.ascontiguousarray(Bm.T),
    )


def plane_indices(nq: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(axial, v, w) entries of z = [q, q'] (q of beam.BeamModel: n_q = 1 + 5 (N - 1))."""
    if (nq - 1) % DOF_PER_NODE:
        raise ValueError(f"nq: must be 1 + {DOF_PER_NODE} (N - 1), got {nq}")
    base = 1 + DOF_PER_NODE * np.arange((nq - 1) // DOF_PER_NODE)
    q_ax = np.concatenate([[0], base + S])
    q_v = np.stack([base + V, base + PHI], 1).ravel()
    q_w = np.stack([base + W, base + THETA], 1).ravel()
    return tuple(np.concatenate([q, q + nq]) for q in (q_ax, q_v, q_w))


def planes(Phi: np.ndarray) -> Planes:
    """Split Phi (2 n_q, 2 n_q) into its planes (checked: the off-plane entries must be exactly
    zero and the v and w blocks equal to SAME_BLOCK_RTOL); otherwise one dense block."""
    Phi = np.asarray(Phi, dtype=float)
    n = Phi.shape[0]
    ax, bv, bw = plane_indices(n // 2)
    groups = (ax, bv, bw)
    decoupled = all(
        not np.any(Phi[np.ix_(g, h)]) for i, g in enumerate(groups) for j, h in enumerate(groups) if i != j
    )
    Bv, Bw = Phi[np.ix_(bv, bv)], Phi[np.ix_(bw, bw)]
    scale = np.abs(Bv).sum(axis=1, keepdims=True) + 1e-300
    if decoupled and np.all(np.abs(Bv - Bw) <= SAME_BLOCK_RTOL * scale):
        return _pack(ax, bv, bw, Phi[np.ix_(ax, ax)], 0.5 * (Bv + Bw))
    log.warning("propagator: planes do not decouple; the free step uses the dense product")
    every = np.arange(n)
    empty = np.zeros(0, np.int64)
    return _pack(every, empty, empty, Phi, np.zeros((0, 0)))


def macs(pl: Planes) -> tuple[int, int]:
    """(multiply-adds per row of this product (unpadded), of the dense product with Phi)."""
    n = len(pl.ax) + 2 * len(pl.bv)
    return len(pl.ax) ** 2 + 2 * len(pl.bv) ** 2, n * n


def dense_sequential(Phi: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Reference: Phi z summed term by term in order (numpy, slow): what :func:`product` gives
    bitwise for finite z when the planes decouple (with the v and w blocks both set to their
    mean)."""
    y = np.zeros(Phi.shape[0])
    for j in range(Phi.shape[1]):
        y = y + Phi[:, j] * z[j]
    return y


def matmul_sequential(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B summed term by term in order (c = c + a_k b_k, each step rounded; elementwise numpy, no
    BLAS): the same bits whatever BLAS, its kernels and its thread count. For the engine's constant
    maps (Engine: betaGT, W, V), whose bits a BLAS product made depend on OPENBLAS_NUM_THREADS: a
    sweep on Dask workers (one BLAS thread each) differed from the same sweep in one process in the
    last bits of 3245 of 4000 lines and in 3 arrival times (session 7)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[0]:
        raise ValueError(f"matmul_sequential: shapes {A.shape} and {B.shape} do not chain")
    C = np.zeros((A.shape[0], B.shape[1]))
    for k in range(A.shape[1]):
        C += A[:, k, None] * B[k][None, :]
    return C


@numba.njit(cache=True)
def _cols(M, X, Y, C):
    """Y[:, :C] = M X[:, :C]. M (m, n), m and n multiples of 4; X (n, >= C), Y (m, >= C).
    Each Y[i, c] is summed over j in order; the vector lanes run over c (a long loop: C of 64 and
    more keeps the four accumulated rows streaming; measured 11-13 multiply-adds per ns here)."""
    m, n = M.shape
    for i in range(0, m, 4):
        for c in range(C):
            Y[i, c] = 0.0
            Y[i + 1, c] = 0.0
            Y[i + 2, c] = 0.0
            Y[i + 3, c] = 0.0
        for j in range(0, n, 4):
            p0, p1, p2, p3 = M[i, j], M[i, j + 1], M[i, j + 2], M[i, j + 3]
            q0, q1, q2, q3 = M[i + 1, j], M[i + 1, j + 1], M[i + 1, j + 2], M[i + 1, j + 3]
            r0, r1, r2, r3 = M[i + 2, j], M[i + 2, j + 1], M[i + 2, j + 2], M[i + 2, j + 3]
            s0, s1, s2, s3 = M[i + 3, j], M[i + 3, j + 1], M[i + 3, j + 2], M[i + 3, j + 3]
            for c in range(C):
                x0, x1, x2, x3 = X[j, c], X[j + 1, c], X[j + 2, c], X[j + 3, c]
                Y[i, c] = (((Y[i, c] + p0 * x0) + p1 * x1) + p2 * x2) + p3 * x3
                Y[i + 1, c] = (((Y[i + 1, c] + q0 * x0) + q1 * x1) + q2 * x2) + q3 * x3
                Y[i + 2, c] = (((Y[i + 2, c] + r0 * x0) + r1 * x1) + r2 * x2) + r3 * x3
                Y[i + 3, c] = (((Y[i + 3, c] + s0 * x0) + s1 * x1) + s2 * x2) + s3 * x3


@numba.njit(cache=True)
def _row1(MT, x, y):
    """y = M x from MT = M.T (n, m), n a multiple of 4; the vector lanes run over the outputs."""
    n, m = MT.shape
    for i in range(m):
        y[i] = 0.0
    for j in range(0, n, 4):
        a0, a1, a2, a3 = x[j], x[j + 1], x[j + 2], x[j + 3]
        for i in range(m):
            y[i] = (((y[i] + MT[j, i] * a0) + MT[j + 1, i] * a1) + MT[j + 2, i] * a2) + MT[j + 3, i] * a3


@numba.njit(cache=True)
def _row2(MT, x1, x2, y1, y2):
    """y1 = M x1 and y2 = M x2 (the v and w planes of one row) sharing the loads of MT."""
    n, m = MT.shape
    for i in range(m):
        y1[i] = 0.0
        y2[i] = 0.0
    for j in range(0, n, 4):
        a0, a1, a2, a3 = x1[j], x1[j + 1], x1[j + 2], x1[j + 3]
        b0, b1, b2, b3 = x2[j], x2[j + 1], x2[j + 2], x2[j + 3]
        for i in range(m):
            m0, m1, m2, m3 = MT[j, i], MT[j + 1, i], MT[j + 2, i], MT[j + 3, i]
            y1[i] = (((y1[i] + m0 * a0) + m1 * a1) + m2 * a2) + m3 * a3
            y2[i] = (((y2[i] + m0 * b0) + m1 * b1) + m2 * b2) + m3 * b3


@numba.njit(cache=True)
def product(Z, pl, alive, out, chunk):
    """out[b] = Phi Z[b] for every alive row b (others untouched). Z, out (B, 2 n_q); pl: Planes;
    chunk: rows per column product (tuning only). The bits of a row do not depend on the batch."""
    ax, bv, bw, A, AT, Bm, BmT = pl
    B = Z.shape[0]
    na, nb = ax.shape[0], bv.shape[0]
    ma, nap = A.shape
    mb, nbp = Bm.shape
    rows = np.empty(B, np.int64)
    k = 0
    for b in range(B):
        if alive[b]:
            rows[k] = b
            k += 1
    if k == 0:
        return
    if k < ROW_FORM_BELOW:
        xa = np.zeros(nap)
        ya = np.empty(ma)
        xv = np.zeros(nbp)
        xw = np.zeros(nbp)
        yv = np.empty(mb)
        yw = np.empty(mb)
        for r in range(k):
            b = rows[r]
            for i in range(na):
                xa[i] = Z[b, ax[i]]
            for i in range(nb):
                xv[i] = Z[b, bv[i]]
                xw[i] = Z[b, bw[i]]
            _row1(AT, xa, ya)
            for i in range(na):
                out[b, ax[i]] = ya[i]
            if nb > 0:
                _row2(BmT, xv, xw, yv, yw)
                for i in range(nb):
                    out[b, bv[i]] = yv[i]
                    out[b, bw[i]] = yw[i]
        return
    ch = min(chunk, k)
    # columns padded to a multiple of 4 (no scalar remainder loop); padded columns are not read back
    ca = -(-ch // 4) * 4
    Xa = np.zeros((nap, ca))
    Ya = np.empty((ma, ca))
    Xb = np.zeros((nbp, 2 * ca))
    Yb = np.empty((mb, 2 * ca))
    for r0 in range(0, k, ch):
        w = min(ch, k - r0)
        for c in range(w):
            b = rows[r0 + c]
            for i in range(na):
                Xa[i, c] = Z[b, ax[i]]
            for i in range(nb):
                Xb[i, c] = Z[b, bv[i]]
                Xb[i, w + c] = Z[b, bw[i]]
        _cols(A, Xa, Ya, -(-w // 4) * 4)
        if nb > 0:
            _cols(Bm, Xb, Yb, -(-2 * w // 4) * 4)
        for c in range(w):
            b = rows[r0 + c]
            for i in range(na):
                out[b, ax[i]] = Ya[i, c]
            for i in range(nb):
                out[b, bv[i]] = Yb[i, c]
                out[b, bw[i]] = Yb[i, w + c]


def _drop_stale_engine_cache() -> None:
    """numba keys a cached function by the hash of its own source file, but the engine's kernels in
    _kernels.py compile this module's kernels into themselves: after a change to this file alone they
    would load stale machine code. So their cached code is dropped (and recompiled on first use)
    whenever this file's hash differs from the one recorded in the cache folder."""
    try:
        folder = Path(_cols._cache._cache_path)  # numba's cache folder for this package folder
        digest = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
        mark = folder / "_product.sha256"
        if mark.is_file() and mark.read_text() == digest:
            return
        for f in folder.glob("_kernels.*.nb[ic]"):
            f.unlink(missing_ok=True)
        mark.write_text(digest)
    except (AttributeError, OSError) as exc:  # no cache folder (read-only install): nothing is cached
        log.debug("product: could not check the engine's kernel cache: %s", exc)


_drop_stale_engine_cache()
