"""The compiled contact solve (the laws of contact.py and tissue.py): per insertion and step, the normal
forces of every contact constraint as a complementarity problem over the points near tissue, then
Coulomb friction, then the normal forces again with friction's displacement. Pure functions on
arrays, compiled once per machine (numba, cache=True)."""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .tissue import LAW_PAPER

__all__ = ["Work", "contact_forces", "couplings_bound", "new_work"]

#: the solve's scratch arrays, allocated once per step for the whole batch (new_work) and sized for the
#: largest number of constraints a row can have: a row's solve then allocates nothing (numba's small
#: arrays cost some 50-100 ns each, and a row's solve used to make some fifty of them: a third of its
#: time). Every value is computed by the same operations in the same order as with fresh arrays.
Work = namedtuple(
    "Work",
    [
        "ids",  # (S,) int: the candidate slots of the row
        "pid",  # (S,) int: their sample points
        "n",  # (S, 3) their normals
        "dpred",  # (S,) predicted end-of-step depths
        "inS",  # (S,) bool: the working set
        "law",  # (6, S) the slots' affine laws (A, c, h, ks, h2, kb)
        "ff",  # (S, 3) friction forces
        "f",  # (S,) normal forces over the candidates (_lcp_near's result)
        "sidx",  # (S,) int: the working set's members
        "cbuf",  # (S * S,) the working set's coupling matrix
        "rhs",  # (S,) its right-hand side
        "sub",  # (6, S) its laws
        "fsol",  # (S,) the working set's forces (the inner solves' result)
        "flag",  # (S,) bool: the active set (_solve_active)
        "seg",  # (S,) int: the law segments (_solve_law)
        "idx",  # (S,) int: the active or closed members of the inner solve
        "mbuf",  # (S * S,) the inner solve's matrix (factorised in place)
        "r",  # (S,) its right-hand side
        "v3",  # (3, 3) a point's velocity, its tangential part and direction (friction)
        "act",  # (S,) int: the candidates with a force (the sums over them skip the others)
    ],
)


@numba.njit(cache=True)
def new_work(S: int) -> Work:
    """Scratch arrays for rows of up to S constraint slots."""
    return Work(
        np.empty(S, np.int64), np.empty(S, np.int64), np.empty((S, 3)), np.empty(S), np.zeros(S, np.bool_),
        np.empty((6, S)), np.zeros((S, 3)), np.zeros(S), np.empty(S, np.int64), np.empty(S * S), np.empty(S),
        np.empty((6, S)), np.zeros(S), np.zeros(S, np.bool_), np.zeros(S, np.int64), np.empty(S, np.int64),
        np.empty(S * S), np.empty(S), np.empty((3, 3)), np.empty(S, np.int64),
    )  # fmt: skip


#: the coupling bound's widening (relative to the bound, and to the depth): covers the rounding of
#: the exact sums it stands for, which are of 9 + ms terms
BOUND_SLACK = 1.0 + 1e-9
BOUND_SLACK_ABS = 1e-12


@numba.njit(cache=True)
def _chol_solve(A, b, n):
    """Solve A x = b in place (x in b) for a small symmetric positive definite A (Cholesky)."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        d = np.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * b[k]
        b[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= A[k, i] * b[k]
        b[i] = s / A[i, i]


@numba.njit(cache=True, inline="always")
def _indices(mask, m, out) -> int:
    """The positions k < m where mask[k] is true (non-zero), ascending, into out; returns their number
    (np.nonzero without the allocation)."""
    n = 0
    for k in range(m):
        if mask[k]:
            out[n] = k
            n += 1
    return n


@numba.njit(cache=True)
def _solve_on(C, rhs, lam, active, f, m, idx, mbuf, r):
    """f = solution of (I + lam C_AA) f_A = lam rhs_A on the active set A, 0 elsewhere (f[:m]; idx, mbuf,
    r: scratch)."""
    na = _indices(active, m, idx)
    f[:m] = 0.0
    if na == 0:
        return
    A = mbuf[: na * na].reshape((na, na))
    b = r[:na]
    for a in range(na):
        b[a] = lam * rhs[idx[a]]
        for c in range(na):
            A[a, c] = lam * C[idx[a], idx[c]]
        A[a, a] += 1.0
    _chol_solve(A, b, na)
    for a in range(na):
        f[idx[a]] = b[a]


@numba.njit(cache=True)
def _solve_active(C, rhs, lam, m):
    """Normal forces f of the contact complementarity problem: for every point k either
    f_k = lam (rhs_k - (C f)_k) > 0 (in contact at the end of the step) or f_k = 0 and
    rhs_k - (C f)_k <= 0 (clear of tissue at the end of the step, counting the push of the other
    contacts). (I / lam + C) is symmetric positive definite, so the solution is unique (see
    _solve_active_in; this form allocates its scratch)."""
    w = new_work(m)
    return _solve_active_in(C, rhs, lam, m, w.flag, w.fsol, w.idx, w.mbuf, w.r)[:m].copy()


@numba.njit(cache=True)
def _solve_active_in(C, rhs, lam, m, active, f, idx, mbuf, r):
    """_solve_active in the scratch arrays active, f (the result, f[:m]), idx, mbuf, r.

    Block principal pivoting (points enter when the other contacts push them into tissue, leave when
    their force would pull); projected Gauss-Seidel finishes the rare case that cycles."""
    for k in range(m):
        active[k] = rhs[k] > 0.0
    f[:m] = 0.0
    tol = 1e-12
    for _it in range(3 * m + 3):
        _solve_on(C, rhs, lam, active, f, m, idx, mbuf, r)
        changed = False
        for k in range(m):
            if active[k]:
                if f[k] < 0.0:
                    active[k] = False
                    changed = True
            else:
                g = rhs[k]
                for l in range(m):
                    g -= C[k, l] * f[l]
                if g > tol * (abs(rhs[k]) + 1e-9):
                    active[k] = True
                    changed = True
        if not changed:
            return f
    # projected Gauss-Seidel on (I / lam + C) f = rhs, f >= 0, from the last iterate
    return _pgs(C, rhs, f, m, lam, False, rhs, rhs, rhs, rhs, rhs, rhs)


@numba.njit(cache=True)
def _pgs(C, rhs, f, m, lam, use_law, A, c, h, ks, h2, kb):
    """Projected Gauss-Seidel from the iterate f (clipped to f >= 0), for the rare case where the
    pivoting cycles: each point's force against the others held fixed, by the paper's spring
    (f = max(r / (1 / lam + C_kk), 0)) or by the layered law (_scalar_law; A..kb per point, unread for
    the spring)."""
    for k in range(m):
        f[k] = max(f[k], 0.0)
    for _sweep in range(500):
        delta = 0.0
        for k in range(m):
            r = rhs[k]
            for l in range(m):
                if l != k:
                    r -= C[k, l] * f[l]
            if use_law:
                new = _scalar_law(r, C[k, k], A[k], c[k], h[k], ks[k], h2[k], kb[k])
            else:
                new = max(r / (1.0 / lam + C[k, k]), 0.0)
            delta = max(delta, abs(new - f[k]))
            f[k] = new
        if delta <= 1e-14:
            break
    return f


@numba.njit(cache=True)
def _law_force(d, A, c, h, ks, h2, kb):
    """The mucosa law's end-of-step force at end-of-step depth d (tissue.py): the layer A d + c, the
    support ks (d - h) past h, the stop kb (d - h2) past h2; never pulls."""
    f = A * d + c
    if d > h:
        f += ks * (d - h)
    if d > h2:
        f += kb * (d - h2)
    return max(f, 0.0)


@numba.njit(cache=True)
def _law_segment(d, A, c, h, ks, h2, kb):
    """0: open (no force), 1: in the layer, 2: on the support, 3: at the stop."""
    if _law_force(d, A, c, h, ks, h2, kb) <= 0.0:
        return 0
    if d > h2:
        return 3
    return 2 if d > h else 1


@numba.njit(cache=True)
def _segment_affine(s, A, c, h, ks, h2, kb):
    """(slope, intercept) of segment s (1-3) of the law: f = slope d + intercept."""
    a, b = A, c
    if s >= 2:
        a += ks
        b -= ks * h
    if s == 3:
        a += kb
        b -= kb * h2
    return a, b


@numba.njit(cache=True)
def _solve_law_on(C, rhs, seg, A, c, h, ks, h2, kb, f, m, idx, mbuf, r):
    """f on the closed points for their segments' affine laws f = a (rhs - C f) + b, i.e. the symmetric
    positive definite (diag(1/a) + C_SS) f_S = rhs_S + b_S / a_S; 0 on the open points (f[:m]; idx,
    mbuf, r: scratch)."""
    na = _indices(seg, m, idx)
    f[:m] = 0.0
    if na == 0:
        return
    M = mbuf[: na * na].reshape((na, na))
    rr = r[:na]
    for i in range(na):
        k = idx[i]
        a, b = _segment_affine(seg[k], A[k], c[k], h[k], ks[k], h2[k], kb[k])
        rr[i] = rhs[k] + b / a
        for j in range(na):
            M[i, j] = C[k, idx[j]]
        M[i, i] += 1.0 / a
    _chol_solve(M, rr, na)
    for i in range(na):
        f[idx[i]] = rr[i]


@numba.njit(cache=True)
def _scalar_law(r, ckk, A, c, h, ks, h2, kb):
    """The force f = phi(r - ckk f) of one point against the rest held fixed (projected Gauss-Seidel):
    the segment whose affine law puts the end-of-step depth inside it."""
    for s in range(1, 4):
        a, b = _segment_affine(s, A, c, h, ks, h2, kb)
        fs = (a * r + b) / (1.0 + a * ckk)
        g = r - ckk * fs
        lo = -np.inf if s == 1 else (h if s == 2 else h2)
        hi = h if s == 1 else (h2 if s == 2 else np.inf)
        if fs > 0.0 and lo < g <= hi:
            return fs
    return 0.0


@numba.njit(cache=True)
def _solve_law(C, rhs, A, c, h, ks, h2, kb, m, seg, f, idx, mbuf, r):
    """Normal forces of the mucosa law's complementarity problem: for every point k,
    f_k = phi_k(rhs_k - (C f)_k) with phi_k the piecewise affine, convex, increasing law of layer,
    support and stop (tissue.py). Segment pivoting (each point's segment from its end-of-step depth, as
    block principal pivoting does for the paper's law), then projected Gauss-Seidel on the scalar laws
    from the last iterate if it cycles. seg, f (the result, f[:m]), idx, mbuf, r: scratch."""
    for k in range(m):
        seg[k] = _law_segment(rhs[k], A[k], c[k], h[k], ks[k], h2[k], kb[k])
    f[:m] = 0.0
    tol = 1e-12
    for _it in range(3 * m + 3):
        _solve_law_on(C, rhs, seg, A, c, h, ks, h2, kb, f, m, idx, mbuf, r)
        changed = False
        for k in range(m):
            if seg[k] > 0 and f[k] < 0.0:
                seg[k] = 0
                changed = True
                continue
            g = rhs[k]
            for l in range(m):
                g -= C[k, l] * f[l]
            s = _law_segment(g, A[k], c[k], h[k], ks[k], h2[k], kb[k])
            if seg[k] == 0 and s > 0 and A[k] * g + c[k] <= tol * (A[k] * abs(rhs[k]) + abs(c[k]) + 1e-12):
                s = 0  # rounding at the threshold: stays open (as _solve_active's tolerance)
            if s != seg[k]:
                seg[k] = s
                changed = True
        if not changed:
            return f
    return _pgs(C, rhs, f, m, 1.0, True, A, c, h, ks, h2, kb)


@numba.njit(cache=True, inline="always")
def _coupling(W, n, i, pi, j, pj):
    """n_i . W[pi:pi+3, pj:pj+3] . n_j: the normal displacement over the step of constraint i per unit
    normal force held at constraint j (pi, pj: the first rows of their sample points in W)."""
    s = 0.0
    for c in range(3):
        for d in range(3):
            s += n[i, c] * W[pi + c, pj + d] * n[j, d]
    return s


@numba.njit(cache=True)
def _lcp_near(W, Wb, ids, n, dpred, lam, use_law, A, c, h, ks, h2, kb, inS, m, w):
    """Normal forces (w.f[:m]) over the m near points: the complementarity problem, solved on a working
    set inS (points predicted to penetrate) that grows while the solution pushes another near point
    into tissue. The result equals the solve over all m points; building C only for the working set
    keeps the cost at |S|^2 + m |active| instead of m^2. The paper's spring (``use_law`` False: force
    lam d, _solve_active) or the piecewise-affine law of layer, support and stop (A, c, h, ks, h2, kb
    per point: _solve_law, a point joins where its law's force at its depth is positive); the two share
    this loop and C, each solve keeps its own arithmetic (the paper law's bits). w: the scratch (Work).

    Whether the solution pushes a point outside the working set into tissue is first asked of a bound:
    Wb[i, j] >= |n_i . W_ij . n_j| for unit normals (the Frobenius norm of the 3 x 3 block, widened),
    so dpred_k + sum_a Wb fS_a bounds the point's end-of-step depth from above; where even that bound
    leaves it open (its law gives no force: the laws are increasing), the exact sum is not needed. The
    decision is the exact sum's (float operations are monotone), so no bit changes."""
    f = w.f
    S = w.sidx
    for _round in range(m + 1):
        ms = _indices(inS, m, S)
        f[:m] = 0.0
        if ms == 0:
            return f
        C = w.cbuf[: ms * ms].reshape((ms, ms))
        for a in range(ms):
            for c2 in range(a, ms):
                cc = _coupling(W, n, S[a], 3 * ids[S[a]], S[c2], 3 * ids[S[c2]])
                C[a, c2] = cc
                C[c2, a] = cc
        rhs = w.rhs[:ms]
        for a in range(ms):
            rhs[a] = dpred[S[a]]
        if use_law:  # the working set's laws
            sub = w.sub
            for a in range(ms):
                k = S[a]
                sub[0, a], sub[1, a], sub[2, a] = A[k], c[k], h[k]
                sub[3, a], sub[4, a], sub[5, a] = ks[k], h2[k], kb[k]
            fS = _solve_law(
                C, rhs, sub[0, :ms], sub[1, :ms], sub[2, :ms], sub[3, :ms], sub[4, :ms], sub[5, :ms], ms,
                w.seg, w.fsol, w.idx, w.mbuf, w.r,
            )  # fmt: skip
        else:
            fS = _solve_active_in(C, rhs, lam, ms, w.flag, w.fsol, w.idx, w.mbuf, w.r)
        for a in range(ms):
            f[S[a]] = fS[a]
        added = False
        for k in range(m):
            if inS[k]:
                continue
            ub = 0.0
            for a in range(ms):
                if fS[a] > 0.0:
                    ub += Wb[ids[k], ids[S[a]]] * fS[a]
            ub = dpred[k] + BOUND_SLACK * ub + BOUND_SLACK_ABS * abs(dpred[k])
            if not (_law_force(ub, A[k], c[k], h[k], ks[k], h2[k], kb[k]) > 0.0 if use_law else ub > 0.0):
                continue  # open even at the bound
            g = dpred[k]
            for a in range(ms):
                if fS[a] > 0.0:
                    g -= _coupling(W, n, k, 3 * ids[k], S[a], 3 * ids[S[a]]) * fS[a]
            pushed = _law_force(g, A[k], c[k], h[k], ks[k], h2[k], kb[k]) > 0.0 if use_law else g > 0.0
            if pushed:
                inS[k] = True
                added = True
        if not added:
            return f
    return f


@numba.njit(cache=True)
def _less_pushed(W, n, pid, ff, act, na, m, dpred):
    """dpred[k] -= sum over the friction forces ff[l] (l in act[:na]) of n_k . W_kl . ff_l, for every
    k < m. Four points at a time: a point's sum is one chain of additions, each waiting on the one
    before, so four chains side by side overlap; each keeps its own terms in its own order (no
    reassociation without fastmath), so the bits are those of one point at a time."""
    k = 0
    while k + 4 <= m:
        p0, p1, p2, p3 = 3 * pid[k], 3 * pid[k + 1], 3 * pid[k + 2], 3 * pid[k + 3]
        s0 = s1 = s2 = s3 = 0.0
        for il in range(na):
            l = act[il]
            pl = 3 * pid[l]
            for c in range(3):
                for d in range(3):
                    f = ff[l, d]
                    s0 += n[k, c] * W[p0 + c, pl + d] * f
                    s1 += n[k + 1, c] * W[p1 + c, pl + d] * f
                    s2 += n[k + 2, c] * W[p2 + c, pl + d] * f
                    s3 += n[k + 3, c] * W[p3 + c, pl + d] * f
        dpred[k] -= s0
        dpred[k + 1] -= s1
        dpred[k + 2] -= s2
        dpred[k + 3] -= s3
        k += 4
    while k < m:
        pk = 3 * pid[k]
        s = 0.0
        for il in range(na):
            l = act[il]
            pl = 3 * pid[l]
            for c in range(3):
                for d in range(3):
                    s += n[k, c] * W[pk + c, pl + d] * ff[l, d]
        dpred[k] -= s
        k += 1


@numba.njit(cache=True)
def _end_depths(W, n, pid, fn, act, na, m, dpred, gout, ids):
    """gout[ids[k]] = dpred[k] - sum over the forces fn[l] (l in act[:na]) of (n_k . W_kl . n_l) fn_l
    (_coupling's order) for every k < m: the end-of-step depths, four points at a time as
    _less_pushed. (Not one function with it: here each coupling is summed first and then times the
    force, there every term goes into one sum; the orders, and so the bits, differ.)"""
    k = 0
    while k + 4 <= m:
        p0, p1, p2, p3 = 3 * pid[k], 3 * pid[k + 1], 3 * pid[k + 2], 3 * pid[k + 3]
        g0, g1, g2, g3 = dpred[k], dpred[k + 1], dpred[k + 2], dpred[k + 3]
        for il in range(na):
            l = act[il]
            pl = 3 * pid[l]
            c0 = c1 = c2 = c3 = 0.0
            for c in range(3):
                for d in range(3):
                    nd = n[l, d]
                    c0 += n[k, c] * W[p0 + c, pl + d] * nd
                    c1 += n[k + 1, c] * W[p1 + c, pl + d] * nd
                    c2 += n[k + 2, c] * W[p2 + c, pl + d] * nd
                    c3 += n[k + 3, c] * W[p3 + c, pl + d] * nd
            f = fn[l]
            g0 -= c0 * f
            g1 -= c1 * f
            g2 -= c2 * f
            g3 -= c3 * f
        gout[ids[k]] = g0
        gout[ids[k + 1]] = g1
        gout[ids[k + 2]] = g2
        gout[ids[k + 3]] = g3
        k += 4
    while k < m:
        g = dpred[k]
        for il in range(na):
            l = act[il]
            g -= _coupling(W, n, k, 3 * pid[k], l, 3 * pid[l]) * fn[l]
        gout[ids[k]] = g
        k += 1


def couplings_bound(W: np.ndarray) -> np.ndarray:
    """(P, P): for each pair of sample points a bound of |a . W_ij . b| over unit vectors a, b (the
    Frobenius norm of the 3 x 3 block W[3i:3i+3, 3j:3j+3], which bounds its spectral norm), widened by
    1e-9 against its own rounding."""
    P = W.shape[0] // 3
    blocks = W.reshape(P, 3, P, 3)
    return np.sqrt((blocks**2).sum(axis=(1, 3))) * (1.0 + 1e-9)


@numba.njit(cache=True)
def _paper_stop(depth, ids, lam, stop, recovery, kstop, la, lc, lh, lk, lh2, lb, m):
    """The paper's spring with the stop behind it, as a law of _solve_law: lam d, + kstop (d - s) past
    s = max(stop, depth now - recovery) (a point found past the stop is let out gently)."""
    for k in range(m):
        s = max(stop, depth[ids[k]] - recovery)
        la[k], lc[k], lh[k], lk[k], lh2[k], lb[k] = lam, 0.0, s, kstop, np.inf, 0.0


@numba.njit(cache=True)
def _exceeds(fn, lam, stop, m):
    """Whether a paper-law force puts its point deeper than the stop (depth f / lam at the step's end)."""
    for k in range(m):
        if fn[k] > lam * stop:
            return True
    return False


@numba.njit(cache=True)
def contact_forces(
    implicit, lam, mu, depth, nrm, dpos, vnow, vfree, W, Wb, V, cand, out, pt, law, LA, LC, LH, LK, LH2, LB,
    stop, recovery, kstop, gout, capped, w,
):  # fmt: skip
    """Point forces (local frame) for rows of a batch.

    depth (B, P) current penetration; nrm (B, P, 3) local outward normals; dpos (B, P, 3) free-step
    displacement; vnow, vfree (B, P, 3) point velocities now / after a free step; W, V (3P, 3P)
    displacement / velocity response per unit point force held over the step; Wb (P, P) a bound of
    W's 3 x 3 blocks (couplings_bound); cand (B, P) bool.
    The P slots are contact constraints: slot s belongs to sample point pt[s] (a point may carry two,
    one per wall of a slit). Writes out (B, P, 3) per slot and returns the number of active contacts
    per row.

    law: LAW_PAPER (force lam * depth) or LAW_MUCOSA (per slot the end-of-step law
    f = max(0, LA d + LC + LK max(0, d - LH) + LB max(0, d - LH2)), see tissue.py). gout (B, P):
    predicted end-of-step depth of each candidate slot (the mucosa law's state update, the compression
    statistics). capped (B,): number of points whose friction hit the Coulomb limit (sliding).

    The stop (implicit scheme, both laws): no point's end-of-step depth goes past ``stop`` (m; or, for
    a point already past it, its depth now less ``recovery``: a stiff stop that threw it out within one
    step would kick the swab with kstop times the overshoot) but by force / kstop (kstop per slot: LB for the mucosa law, the scalar ``kstop`` for the paper's). The
    paper law is solved as the paper has it; only where that solution puts a point past the stop is
    the row solved again with the stop as a second segment (so a run that never reaches it keeps its
    bits). w: the scratch (new_work, for at least P slots)."""
    B, P = depth.shape
    nact = np.zeros(B, np.int64)
    for b in range(B):
        capped[b] = 0
        for p in range(P):
            gout[b, p] = depth[b, p]
            out[b, p, 0] = 0.0
            out[b, p, 1] = 0.0
            out[b, p, 2] = 0.0
        ids, n, pid = w.ids, w.n, w.pid
        m = _indices(cand[b], P, ids)
        if m == 0:
            continue
        for k in range(m):
            n[k, 0], n[k, 1], n[k, 2] = nrm[b, ids[k], 0], nrm[b, ids[k], 1], nrm[b, ids[k], 2]
            pid[k] = pt[ids[k]]
        if not implicit:
            for k in range(m):
                p = ids[k]
                if law == LAW_PAPER:
                    fn = lam * max(depth[b, p], 0.0)
                else:
                    fn = _law_force(depth[b, p], LA[b, p], LC[b, p], LH[b, p], LK[b, p], LH2[b, p], LB[b, p])
                if fn <= 0.0:
                    continue
                vn = vnow[b, p, 0] * n[k, 0] + vnow[b, p, 1] * n[k, 1] + vnow[b, p, 2] * n[k, 2]
                vt = vnow[b, p] - vn * n[k]
                sp = np.sqrt(vt[0] ** 2 + vt[1] ** 2 + vt[2] ** 2)
                for c in range(3):
                    out[b, p, c] = fn * n[k, c] - (mu * fn * vt[c] / sp if sp > 1e-12 else 0.0)
                nact[b] += 1
            continue
        # implicit: predicted end-of-step depth of a free step, then the complementarity problem
        dpred = w.dpred
        for k in range(m):
            p = ids[k]
            dpred[k] = depth[b, p] - (
                dpos[b, p, 0] * n[k, 0] + dpos[b, p, 1] * n[k, 1] + dpos[b, p, 2] * n[k, 2]
            )
        inS = w.inS
        inS[:m] = False
        la, lc, lh, lk, lh2, lb = w.law[0], w.law[1], w.law[2], w.law[3], w.law[4], w.law[5]
        use_law = law != LAW_PAPER
        if use_law:
            for k in range(m):
                p = ids[k]
                la[k], lc[k], lh[k], lk[k], lh2[k], lb[k] = (
                    LA[b, p],
                    LC[b, p],
                    LH[b, p],
                    LK[b, p],
                    LH2[b, p],
                    LB[b, p],
                )
        for k in range(m):
            if use_law:
                inS[k] = _law_force(dpred[k], la[k], lc[k], lh[k], lk[k], lh2[k], lb[k]) > 0.0
            else:
                inS[k] = dpred[k] > 0.0
        fn = _lcp_near(W, Wb, pid, n, dpred, lam, use_law, la, lc, lh, lk, lh2, lb, inS, m, w)
        if not use_law and _exceeds(fn, lam, stop, m):  # the paper's spring with the stop behind it
            use_law = True
            _paper_stop(depth[b], ids, lam, stop, recovery, kstop, la, lc, lh, lk, lh2, lb, m)
            fn = _lcp_near(W, Wb, pid, n, dpred, lam, True, la, lc, lh, lk, lh2, lb, inS, m, w)
        ff = w.ff
        ff[:m] = 0.0
        anyf = False
        for k in range(m):
            if fn[k] > 0.0:
                anyf = True
        if mu > 0.0 and anyf:
            for k in range(m):
                if fn[k] <= 0.0:
                    continue
                pk = 3 * pid[k]
                v, vt, t = w.v3[0], w.v3[1], w.v3[2]
                for c in range(3):
                    v[c] = vfree[b, ids[k], c]
                for l in range(m):
                    if fn[l] <= 0.0:
                        continue
                    pl = 3 * pid[l]
                    for c in range(3):
                        for d in range(3):
                            v[c] += V[pk + c, pl + d] * fn[l] * n[l, d]
                vn = v[0] * n[k, 0] + v[1] * n[k, 1] + v[2] * n[k, 2]
                for c in range(3):
                    vt[c] = v[c] - vn * n[k, c]
                sp = np.sqrt(vt[0] ** 2 + vt[1] ** 2 + vt[2] ** 2)
                if sp <= 1e-12:
                    continue
                for c in range(3):
                    t[c] = vt[c] / sp
                ckk = 0.0
                for c in range(3):
                    for d in range(3):
                        ckk += t[c] * V[pk + c, pk + d] * t[d]
                fmag = mu * fn[k]
                if ckk > 0.0 and sp / ckk < fmag:
                    fmag = sp / ckk
                else:
                    capped[b] += 1
                for c in range(3):
                    ff[k, c] = -fmag * t[c]
            # re-solve the normal forces with friction's displacement in the prediction (every near
            # point: friction can push a point into tissue too); the sums run over the points with a
            # friction force, in their order (act)
            act = w.act
            na = 0
            for l in range(m):
                if not (ff[l, 0] == 0.0 and ff[l, 1] == 0.0 and ff[l, 2] == 0.0):
                    act[na] = l
                    na += 1
            _less_pushed(W, n, pid, ff, act, na, m, dpred)
            for k in range(m):
                if use_law:
                    inS[k] = inS[k] or _law_force(dpred[k], la[k], lc[k], lh[k], lk[k], lh2[k], lb[k]) > 0.0
                else:
                    inS[k] = inS[k] or dpred[k] > 0.0
            fn = _lcp_near(W, Wb, pid, n, dpred, lam, use_law, la, lc, lh, lk, lh2, lb, inS, m, w)
            if not use_law and _exceeds(fn, lam, stop, m):
                use_law = True
                _paper_stop(depth[b], ids, lam, stop, recovery, kstop, la, lc, lh, lk, lh2, lb, m)
                fn = _lcp_near(W, Wb, pid, n, dpred, lam, True, la, lc, lh, lk, lh2, lb, inS, m, w)
            for k in range(m):
                fm = np.sqrt(ff[k, 0] ** 2 + ff[k, 1] ** 2 + ff[k, 2] ** 2)
                lim = mu * fn[k]
                if fm > lim:
                    capped[b] += 1
                    scale = lim / fm if fm > 0 else 0.0
                    for c in range(3):
                        ff[k, c] *= scale
        if use_law:  # predicted end-of-step depths (the layer's state update, the compression)
            act = w.act
            na = 0
            for l in range(m):  # (a condition, not a mask: no array for it)
                if fn[l] > 0.0:
                    act[na] = l
                    na += 1
            _end_depths(W, n, pid, fn, act, na, m, dpred, gout[b], ids)
        else:  # the paper's spring: the depth at the end of the step is f / lam
            for k in range(m):
                gout[b, ids[k]] = fn[k] / lam
        for k in range(m):
            if fn[k] <= 0.0 and ff[k, 0] == 0.0 and ff[k, 1] == 0.0 and ff[k, 2] == 0.0:
                continue
            p = ids[k]
            for c in range(3):
                out[b, p, c] = fn[k] * n[k, c] + ff[k, c]
            nact[b] += 1
    return nact
