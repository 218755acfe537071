"""Compiled (numba) inner loops of the contact solve. Pure functions on arrays; see contact.py for
the law they implement. Compiled once per machine (cache=True)."""

from __future__ import annotations

import numba
import numpy as np

from ._product import product as _planes_product

__all__ = ["contact_forces"]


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


@numba.njit(cache=True)
def _solve_on(C, rhs, lam, active, f):
    """f = solution of (I + lam C_AA) f_A = lam rhs_A on the active set A, 0 elsewhere."""
    idx = np.nonzero(active)[0]
    na = idx.size
    f[:] = 0.0
    if na == 0:
        return
    A = np.empty((na, na))
    b = np.empty(na)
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
    contacts). (I / lam + C) is symmetric positive definite, so the solution is unique.

    Block principal pivoting (points enter when the other contacts push them into tissue, leave when
    their force would pull); projected Gauss-Seidel finishes the rare case that cycles."""
    active = np.zeros(m, np.bool_)
    for k in range(m):
        active[k] = rhs[k] > 0.0
    f = np.zeros(m)
    tol = 1e-12
    for _it in range(3 * m + 3):
        _solve_on(C, rhs, lam, active, f)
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
    for k in range(m):
        f[k] = max(f[k], 0.0)
    for _sweep in range(500):
        delta = 0.0
        for k in range(m):
            r = rhs[k]
            for l in range(m):
                if l != k:
                    r -= C[k, l] * f[l]
            new = max(r / (1.0 / lam + C[k, k]), 0.0)
            delta = max(delta, abs(new - f[k]))
            f[k] = new
        if delta <= 1e-14:
            break
    return f


@numba.njit(cache=True)
def _lcp_near(W, ids, n, dpred, lam, inS, m):
    """Normal forces (m,) over the m near points: the complementarity problem of _solve_active, solved
    on a working set inS (points predicted to penetrate) that grows while the solution pushes another
    near point into tissue. The result equals the solve over all m points; building C only for the
    working set keeps the cost at |S|^2 + m |active| instead of m^2."""
    f = np.zeros(m)
    for _round in range(m + 1):
        S = np.nonzero(inS)[0]
        ms = S.size
        f[:] = 0.0
        if ms == 0:
            return f
        C = np.empty((ms, ms))
        for a in range(ms):
            pk = 3 * ids[S[a]]
            for c2 in range(a, ms):
                pl = 3 * ids[S[c2]]
                s = 0.0
                for c in range(3):
                    for d in range(3):
                        s += n[S[a], c] * W[pk + c, pl + d] * n[S[c2], d]
                C[a, c2] = s
                C[c2, a] = s
        rhs = np.empty(ms)
        for a in range(ms):
            rhs[a] = dpred[S[a]]
        fS = _solve_active(C, rhs, lam, ms)
        for a in range(ms):
            f[S[a]] = fS[a]
        added = False
        for k in range(m):
            if inS[k]:
                continue
            pk = 3 * ids[k]
            g = dpred[k]
            for a in range(ms):
                if fS[a] <= 0.0:
                    continue
                pl = 3 * ids[S[a]]
                s = 0.0
                for c in range(3):
                    for d in range(3):
                        s += n[k, c] * W[pk + c, pl + d] * n[S[a], d]
                g -= s * fS[a]
            if g > 0.0:
                inS[k] = True
                added = True
        if not added:
            return f
    return f


@numba.njit(cache=True)
def contact_forces(implicit, lam, mu, depth, nrm, dpos, vnow, vfree, W, V, cand, out, pt):
    """Point forces (local frame) for rows of a batch.

    depth (B, P) current penetration; nrm (B, P, 3) local outward normals; dpos (B, P, 3) free-step
    displacement; vnow, vfree (B, P, 3) point velocities now / after a free step; W, V (3P, 3P)
    displacement / velocity response per unit point force held over the step; cand (B, P) bool.
    The P slots are contact constraints: slot s belongs to sample point pt[s] (a point may carry two,
    one per wall of a slit). Writes out (B, P, 3) per slot and returns the number of active contacts
    per row."""
    B, P = depth.shape
    nact = np.zeros(B, np.int64)
    for b in range(B):
        for p in range(P):
            out[b, p, 0] = 0.0
            out[b, p, 1] = 0.0
            out[b, p, 2] = 0.0
        ids = np.nonzero(cand[b])[0]
        m = ids.size
        if m == 0:
            continue
        n = np.empty((m, 3))
        pid = np.empty(m, np.int64)
        for k in range(m):
            n[k] = nrm[b, ids[k]]
            pid[k] = pt[ids[k]]
        if not implicit:
            for k in range(m):
                p = ids[k]
                fn = lam * max(depth[b, p], 0.0)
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
        dpred = np.empty(m)
        for k in range(m):
            p = ids[k]
            dpred[k] = depth[b, p] - (
                dpos[b, p, 0] * n[k, 0] + dpos[b, p, 1] * n[k, 1] + dpos[b, p, 2] * n[k, 2]
            )
        inS = np.zeros(m, np.bool_)
        for k in range(m):
            inS[k] = dpred[k] > 0.0
        fn = _lcp_near(W, pid, n, dpred, lam, inS, m)
        ff = np.zeros((m, 3))
        anyf = False
        for k in range(m):
            if fn[k] > 0.0:
                anyf = True
        if mu > 0.0 and anyf:
            for k in range(m):
                if fn[k] <= 0.0:
                    continue
                pk = 3 * pid[k]
                v = vfree[b, ids[k]].copy()
                for l in range(m):
                    if fn[l] <= 0.0:
                        continue
                    pl = 3 * pid[l]
                    for c in range(3):
                        for d in range(3):
                            v[c] += V[pk + c, pl + d] * fn[l] * n[l, d]
                vn = v[0] * n[k, 0] + v[1] * n[k, 1] + v[2] * n[k, 2]
                vt = v - vn * n[k]
                sp = np.sqrt(vt[0] ** 2 + vt[1] ** 2 + vt[2] ** 2)
                if sp <= 1e-12:
                    continue
                t = vt / sp
                ckk = 0.0
                for c in range(3):
                    for d in range(3):
                        ckk += t[c] * V[pk + c, pk + d] * t[d]
                fmag = mu * fn[k]
                if ckk > 0.0:
                    fmag = min(fmag, sp / ckk)
                ff[k] = -fmag * t
            # re-solve the normal forces with friction's displacement in the prediction (every near
            # point: friction can push a point into tissue too)
            for k in range(m):
                pk = 3 * pid[k]
                s = 0.0
                for l in range(m):
                    if ff[l, 0] == 0.0 and ff[l, 1] == 0.0 and ff[l, 2] == 0.0:
                        continue
                    pl = 3 * pid[l]
                    for c in range(3):
                        for d in range(3):
                            s += n[k, c] * W[pk + c, pl + d] * ff[l, d]
                dpred[k] -= s
                inS[k] = inS[k] or dpred[k] > 0.0
            fn = _lcp_near(W, pid, n, dpred, lam, inS, m)
            for k in range(m):
                fm = np.sqrt(ff[k, 0] ** 2 + ff[k, 1] ** 2 + ff[k, 2] ** 2)
                lim = mu * fn[k]
                if fm > lim:
                    scale = lim / fm if fm > 0 else 0.0
                    for c in range(3):
                        ff[k, c] *= scale
        for k in range(m):
            if fn[k] <= 0.0 and ff[k, 0] == 0.0 and ff[k, 1] == 0.0 and ff[k, 2] == 0.0:
                continue
            p = ids[k]
            for c in range(3):
                out[b, p, c] = fn[k] * n[k, c] + ff[k, c]
            nact[b] += 1
    return nact


@numba.njit(cache=True)
def _csr_dot(indptr, indices, data, x, out):
    """out = A x for a CSR matrix A."""
    for r in range(out.shape[0]):
        acc = 0.0
        for j in range(indptr[r], indptr[r + 1]):
            acc += data[j] * x[indices[j]]
        out[r] = acc


#: bound on a field's gradient for the query skipping: distance(now) >= distance(queried) - LIPSCHITZ
#: |displacement since|. Exact distances have 1; the trilinear interpolant of distance samples
#: has |df/dx_k| <= 1 per axis, so at most sqrt(3), and the clamped box extension adds at most 1;
#: the narrowing tube's radial distance has sqrt(1 + r'^2) <= 1.07.
LIPSCHITZ = 2.0


@numba.njit(cache=True)
def free_step(Z, product, alive, Zfree, chunk):
    """Zfree[b] = Phi Z[b] for the alive rows: the structured product of _product.py (``product`` =
    _product.planes(Phi); ``chunk`` rows per column product, a tuning that changes no bit).

    A row's result must not depend on the batch it is in (single and batched runs must agree, and
    contact dynamics amplify a last-bit difference into a different arrival step: measured, 931 vs
    939 steps). The product sums every element in one fixed order whatever the batch, the row's
    position and the machine's SIMD width, so there is nothing to check at start-up."""
    _planes_product(Z, product, alive, Zfree, chunk)


@numba.njit(cache=True)
def step_pre(
    Z,
    PhiT,
    faB,
    G,
    Sv,
    Sw,
    Wq,
    Kk,
    X0,
    R,
    b0,
    alive,
    step,
    max_steps,
    dt,
    t_mode,
    t_par,
    diverge_energy,
    qpos,
    qdist,
    move,
    radius,
    buffer,
    energy,
    steps,
    reached,
    diverged,
    t_reach,
    tip_out,
    world,
    Zfree,
    need,
    needp,
    U_out,
    U_max,
    product_mode,
):
    """First half of a step for every alive row: positions, arrival and divergence checks, energy
        accumulation (Algorithm 1 line 7), the free step Zfree = Phi z + beta f_a, and whether the row's
        points may be within reach of tissue (field query needed: needp (B, P) per point, need (B,) per
    row). Returns the number of points to query.

        G, Sv, Sw, Wq, Kk are CSR triples (indptr, indices, data); Wq is the increment form (see Engine). t_mode: 0 none, 1 ellipse patch,
        2 plane; t_par its parameters (see Engine._target_spec)."""
    B = Z.shape[0]
    nq = Z.shape[1] // 2
    P = X0.shape[0]
    nQ = Sv[0].shape[0] - 1
    disp = np.empty(3 * P)
    sv = np.empty(nQ)
    sw = np.empty(nQ)
    s2 = np.empty(nQ)
    h = np.empty(P)
    kq = np.empty(nq - 1)
    nneed = 0
    for b in range(B):
        need[b] = False
        for p in range(P):
            needp[b, p] = False
        if not alive[b]:
            continue
        q = Z[b, :nq]
        _csr_dot(G[0], G[1], G[2], q, disp)
        _csr_dot(Sv[0], Sv[1], Sv[2], q, sv)
        _csr_dot(Sw[0], Sw[1], Sw[2], q, sw)
        for r in range(nQ):
            s2[r] = sv[r] * sv[r] + sw[r] * sw[r]
        # foreshortening h(x_p) = 1/2 int_0^x_p (v'^2 + w'^2): Wq holds the increments between
        # consecutive sample points (at most 6 terms each), summed along the swab
        _csr_dot(Wq[0], Wq[1], Wq[2], s2, h)
        for p in range(1, P):
            h[p] += h[p - 1]
        for p in range(P):
            lx = X0[p, 0] + disp[3 * p] - h[p]
            ly = X0[p, 1] + disp[3 * p + 1]
            lz = X0[p, 2] + disp[3 * p + 2]
            for c in range(3):
                world[b, p, c] = b0[b, c] + lx * R[b, 0, c] + ly * R[b, 1, c] + lz * R[b, 2, c]
        tx, ty, tz = world[b, P - 1, 0], world[b, P - 1, 1], world[b, P - 1, 2]
        tip_out[b, 0], tip_out[b, 1], tip_out[b, 2] = tx, ty, tz
        if step > 0 and t_mode != 0:
            rx, ry, rz = tx - t_par[0], ty - t_par[1], tz - t_par[2]
            if t_mode == 1:  # ellipse patch: basis rows a0, a1, normal in t_par[3:12]; sa, sb, tol
                la = rx * t_par[3] + ry * t_par[4] + rz * t_par[5]
                lb = rx * t_par[6] + ry * t_par[7] + rz * t_par[8]
                ln = rx * t_par[9] + ry * t_par[10] + rz * t_par[11]
                qn = np.sqrt((la / t_par[12]) ** 2 + (lb / t_par[13]) ** 2)
                sc = 1.0 / qn if qn > 1.0 else 1.0
                d = np.sqrt((la * (1 - sc)) ** 2 + (lb * (1 - sc)) ** 2 + ln * ln)
                hit = d <= t_par[14]
            else:  # plane: normal in t_par[3:6]
                hit = rx * t_par[3] + ry * t_par[4] + rz * t_par[5] >= 0.0
            if hit:
                reached[b] = True
                t_reach[b] = step * dt
                alive[b] = False
                continue
        if step >= max_steps:  # time limit: the arrival check above was the last thing to do
            continue
        _csr_dot(Kk[0], Kk[1], Kk[2], Z[b, 1:nq], kq)
        u = 0.0
        for j in range(nq - 1):
            u += Z[b, 1 + j] * kq[j]
        u *= 0.5
        U_out[b] = u
        if u > U_max[b]:
            U_max[b] = u
        if not (u <= diverge_energy):  # also catches NaN
            diverged[b] = True
            alive[b] = False
            continue
        energy[b] += dt * u
        steps[b] += 1
        # field query needed? (distance lower bound: last distance - displacement since)
        margin = buffer + 2.0 * move[b]
        for p in range(P):
            dx = world[b, p, 0] - qpos[b, p, 0]
            dy = world[b, p, 1] - qpos[b, p, 1]
            dz = world[b, p, 2] - qpos[b, p, 2]
            if qdist[b, p] - LIPSCHITZ * np.sqrt(dx * dx + dy * dy + dz * dz) - radius < margin:
                needp[b, p] = True
                need[b] = True
                nneed += 1
    # free step for the alive rows, CHUNK rows per product (see free_step)
    free_step(Z, PhiT, alive, Zfree, product_mode)
    for b in range(B):
        if alive[b]:
            for j in range(Z.shape[1]):
                Zfree[b, j] += faB[b, j]
    return nneed


@numba.njit(cache=True)
def step_post(
    implicit,
    lam,
    mu,
    radius,
    buffer,
    Z,
    Zfree,
    G,
    R,
    W,
    V,
    betaGT,
    alive,
    need,
    needp,
    world,
    dist,
    nrm_world,
    probep,
    dist2,
    nrm2_world,
    qpos,
    qdist,
    move,
    move_gain,
    fsum,
    fmax,
    csteps,
    onsets,
    icprev,
    dt,
    force_local,
    in_contact,
    ftot,
):
    """Second half of a step: contact forces from the queried points (dist (B, P), nrm_world (B, P, 3),
    valid where needp; a point not queried is provably more than the margin clear of tissue), added
    to Zfree; statistics; Z <- Zfree for alive rows.

    Where probep, the far side of a point's sphere (world + r n) was queried too (dist2, nrm2_world):
    a second constraint of depth -dist2 along that probe's normal, the opposite wall of a passage
    narrower than the swab (see probe_mask)."""
    B = Z.shape[0]
    P = world.shape[1]
    nq = Z.shape[1] // 2
    dposf = np.empty(3 * P)
    vnowf = np.empty(3 * P)
    vfreef = np.empty(3 * P)
    dq = np.empty(nq)
    S2 = 2 * P  # constraint slots: p (nearest wall) and P + p (the wall across, from the probe)
    depth = np.empty((1, S2))
    nl = np.empty((1, S2, 3))
    dpos = np.empty((1, S2, 3))
    vnow = np.empty((1, S2, 3))
    vfree = np.empty((1, S2, 3))
    cand = np.zeros((1, S2), np.bool_)
    out = np.zeros((1, S2, 3))
    pt = np.empty(S2, np.int64)
    for p in range(P):
        pt[p] = p
        pt[P + p] = p
    for b in range(B):
        ftot[b] = 0.0
        for p in range(P):
            in_contact[b, p] = False
            force_local[b, p, 0] = 0.0
            force_local[b, p, 1] = 0.0
            force_local[b, p, 2] = 0.0
        if not alive[b]:
            continue
        if need[b]:
            margin = buffer + 2.0 * move[b]
            near = False
            for p in range(P):
                if not needp[b, p]:
                    continue
                qdist[b, p] = dist[b, p]
                for c in range(3):
                    qpos[b, p, c] = world[b, p, c]
                if radius - dist[b, p] > -margin:
                    near = True
            if near:
                for j in range(nq):
                    dq[j] = Zfree[b, j] - Z[b, j]
                _csr_dot(G[0], G[1], G[2], dq, dposf)
                _csr_dot(G[0], G[1], G[2], Z[b, nq:], vnowf)
                _csr_dot(G[0], G[1], G[2], Zfree[b, nq:], vfreef)
                anyc = False
                for sl in range(S2):
                    p = pt[sl]
                    if sl < P:
                        ok = needp[b, p]
                        dd = radius - dist[b, p] if ok else -np.inf
                    else:
                        ok = probep[b, p]
                        dd = -dist2[b, p] if ok else -np.inf
                    if not ok:
                        depth[0, sl] = -np.inf
                        cand[0, sl] = False
                        continue
                    depth[0, sl] = dd
                    for c in range(3):
                        if sl < P:
                            nl[0, sl, c] = (
                                nrm_world[b, p, 0] * R[b, c, 0]
                                + nrm_world[b, p, 1] * R[b, c, 1]
                                + nrm_world[b, p, 2] * R[b, c, 2]
                            )
                        else:
                            nl[0, sl, c] = (
                                nrm2_world[b, p, 0] * R[b, c, 0]
                                + nrm2_world[b, p, 1] * R[b, c, 1]
                                + nrm2_world[b, p, 2] * R[b, c, 2]
                            )
                        dpos[0, sl, c] = dposf[3 * p + c]
                        vnow[0, sl, c] = vnowf[3 * p + c]
                        vfree[0, sl, c] = vfreef[3 * p + c]
                    pred = depth[0, sl] - (
                        dpos[0, sl, 0] * nl[0, sl, 0]
                        + dpos[0, sl, 1] * nl[0, sl, 1]
                        + dpos[0, sl, 2] * nl[0, sl, 2]
                    )
                    cand[0, sl] = depth[0, sl] > 0.0 or (implicit and (pred > 0.0 or depth[0, sl] > -margin))
                    anyc = anyc or cand[0, sl]
                if anyc:
                    contact_forces(implicit, lam, mu, depth, nl, dpos, vnow, vfree, W, V, cand, out, pt)
                    for p in range(P):
                        fx = out[0, p, 0] + out[0, P + p, 0]
                        fy = out[0, p, 1] + out[0, P + p, 1]
                        fz = out[0, p, 2] + out[0, P + p, 2]
                        mag = 0.0
                        for sl in (p, P + p):
                            mag += np.sqrt(out[0, sl, 0] ** 2 + out[0, sl, 1] ** 2 + out[0, sl, 2] ** 2)
                        if mag == 0.0:
                            continue
                        in_contact[b, p] = True
                        ftot[b] += mag
                        force_local[b, p, 0] = fx
                        force_local[b, p, 1] = fy
                        force_local[b, p, 2] = fz
                        for j in range(Zfree.shape[1]):
                            Zfree[b, j] += (
                                betaGT[3 * p, j] * fx + betaGT[3 * p + 1, j] * fy + betaGT[3 * p + 2, j] * fz
                            )
        # statistics and state update
        anyc_row = False
        for p in range(P):
            if in_contact[b, p]:
                anyc_row = True
                if not icprev[b, p]:
                    onsets[b] += 1
            icprev[b, p] = in_contact[b, p]
        if anyc_row:
            csteps[b] += 1
            fsum[b] += ftot[b] * dt
            if ftot[b] > fmax[b]:
                fmax[b] = ftot[b]
        mv = 0.0
        for j in range(nq):
            d = abs(Zfree[b, j] - Z[b, j])
            if d > mv:
                mv = d
            Z[b, j] = Zfree[b, j]
        for j in range(nq, 2 * nq):
            Z[b, j] = Zfree[b, j]
        move[b] = mv * move_gain


@numba.njit(cache=True)
def _face_distance(px, y, z, R, dist, normal, i):
    """Distance from (px < 0, y, z) to the tissue of the face plane x = 0 outside an entrance
    circle of radius R centred at y = z = 0, and the unit normal pointing away from it."""
    r = np.sqrt(y * y + z * z)
    gap = max(R - r, 0.0)
    d = np.sqrt(px * px + gap * gap)
    dist[i] = d
    if r > 1e-12:
        gx, gy, gz = px, -gap * y / r, -gap * z / r
    else:
        gx, gy, gz = px, -gap, 0.0
    g = np.sqrt(gx * gx + gy * gy + gz * gz)
    if g > 0.0:
        normal[i, 0], normal[i, 1], normal[i, 2] = gx / g, gy / g, gz / g
    else:
        normal[i, 0], normal[i, 1], normal[i, 2] = -1.0, 0.0, 0.0


@numba.njit(cache=True)
def _face_distance_many(px, y, z, R):
    dist = np.empty(px.size)
    normal = np.empty((px.size, 3))
    for i in range(px.size):
        _face_distance(px[i], y[i], z[i], R, dist, normal, i)
    return dist, normal


@numba.njit(cache=True)
def bent_tube_query(points, a0, a1, centre, a2, a3, bend_radius, bend_angle, radius, dist, normal):
    """Distance field of the bent tube (see fields.BentTubeField); writes dist (P,), normal (P, 3)."""
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        bx, by, bz = 0.0, 0.0, 0.0
        bd = np.inf
        for seg in range(2):
            a = a0 if seg == 0 else a2
            b = a1 if seg == 0 else a3
            abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
            t = ((px - a[0]) * abx + (py - a[1]) * aby + (pz - a[2]) * abz) / (
                abx * abx + aby * aby + abz * abz
            )
            t = min(max(t, 0.0), 1.0)
            cx, cy, cz = a[0] + t * abx, a[1] + t * aby, a[2] + t * abz
            d2 = (cx - px) ** 2 + (cy - py) ** 2 + (cz - pz) ** 2
            if d2 < bd:
                bd, bx, by, bz = d2, cx, cy, cz
        ang = np.arctan2(px - centre[0], -(pz - centre[2]))
        ang = min(max(ang, 0.0), bend_angle)
        cx = centre[0] + bend_radius * np.sin(ang)
        cy = centre[1]
        cz = centre[2] - bend_radius * np.cos(ang)
        d2 = (cx - px) ** 2 + (cy - py) ** 2 + (cz - pz) ** 2
        if d2 < bd:
            bx, by, bz = cx, cy, cz
        rx, ry, rz = px - bx, py - by, pz - bz
        rho = np.sqrt(rx * rx + ry * ry + rz * rz)
        if rho > 1e-12:
            normal[i, 0], normal[i, 1], normal[i, 2] = -rx / rho, -ry / rho, -rz / rho
        else:
            normal[i, 0], normal[i, 1], normal[i, 2] = 0.0, 0.0, 1.0
        if px < 0.0:
            # in front of the head (x < 0) the nearest tissue is the face x = 0 outside the
            # entrance: a true distance (1-Lipschitz, as the engine's query skipping needs)
            _face_distance(px, py - a0[1], pz - a0[2], radius, dist, normal, i)
        else:
            dist[i] = radius - rho


@numba.njit(cache=True)
def grid_query(points, table, origin_scaled, inv_h, qmax, ny, nz, spacing, dist, normal):
    """Trilinear signed distance and interpolated normal from a node table (N, 4) float32 of
    (distance, normal xyz) on a regular grid (see anatomy.sdf.GridField). Points outside the box are
    clamped onto it, their distance increased by the distance to the box. Writes dist, normal."""
    for i in range(points.shape[0]):
        q0 = points[i, 0] * inv_h - origin_scaled[0]
        q1 = points[i, 1] * inv_h - origin_scaled[1]
        q2 = points[i, 2] * inv_h - origin_scaled[2]
        c0 = min(max(q0, 0.0), qmax[0])
        c1 = min(max(q1, 0.0), qmax[1])
        c2 = min(max(q2, 0.0), qmax[2])
        i0, i1, i2 = np.floor(c0), np.floor(c1), np.floor(c2)
        f0, f1, f2 = c0 - i0, c1 - i1, c2 - i2
        base = int(i0) * ny * nz + int(i1) * nz + int(i2)
        acc0 = acc1 = acc2 = acc3 = 0.0
        for di in range(2):
            w0 = f0 if di else 1.0 - f0
            for dj in range(2):
                w1 = f1 if dj else 1.0 - f1
                for dk in range(2):
                    w = w0 * w1 * (f2 if dk else 1.0 - f2)
                    r = base + di * ny * nz + dj * nz + dk
                    acc0 += w * table[r, 0]
                    acc1 += w * table[r, 1]
                    acc2 += w * table[r, 2]
                    acc3 += w * table[r, 3]
        gn = np.sqrt(acc1 * acc1 + acc2 * acc2 + acc3 * acc3)
        if gn == 0.0:  # a critical point (the middle of a symmetric gap): any unit vector will do
            normal[i, 0], normal[i, 1], normal[i, 2] = 0.0, 0.0, 1.0
        else:
            normal[i, 0], normal[i, 1], normal[i, 2] = acc1 / gn, acc2 / gn, acc3 / gn
        o0, o1, o2 = q0 - c0, q1 - c1, q2 - c2
        dist[i] = acc0 + spacing * np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


#: compiled collision fields for the fused loop (see CollisionField.kernel_spec)
FIELD_GRID = 1
FIELD_BENT_TUBE = 2


@numba.njit(cache=True)
def field_query(kind, fpar, table, points, dist, normal):
    """The compiled field of ``kind`` (parameters fpar, node table) at points -> dist, normal."""
    if kind == FIELD_GRID:
        # fpar: origin_scaled (3), qmax (3), inv_h, ny, nz, spacing
        grid_query(
            points, table, fpar[0:3], fpar[6], fpar[3:6], int(fpar[7]), int(fpar[8]), fpar[9], dist, normal
        )
    else:
        # fpar: a0, a1, centre, a2, a3 (3 each), bend_radius, bend_angle, radius
        bent_tube_query(
            points,
            fpar[0:3],
            fpar[3:6],
            fpar[6:9],
            fpar[9:12],
            fpar[12:15],
            fpar[15],
            fpar[16],
            fpar[17],
            dist,
            normal,
        )


@numba.njit(cache=True)
def probe_mask(world, dist, nrm, needp, need, alive, move, radius, buffer, probep, probe_pts):
    """Which points also query the far side of their sphere, world + r n (n the nearest wall's
    normal): those near tissue (depth > -margin). A sphere squeezed into a passage narrower than
    the swab touches both walls, but the distance field names only the nearer one, and which one it
    is flips as the centre crosses the passage's mid-plane: with one constraint the force jumps by
    2 lambda (r - w/2) there, and the held-force step pumped energy into the swab until it was
    expelled (measured on a 1.9 mm slit and the real CBCT case). The probe finds the other wall.
    Writes probep (B, P) and the probe points (in the order of the mask); returns their number."""
    B, P = needp.shape
    k = 0
    for b in range(B):
        for p in range(P):
            probep[b, p] = False
        if not (alive[b] and need[b]):
            continue
        margin = buffer + 2.0 * move[b]
        for p in range(P):
            if needp[b, p] and radius - dist[b, p] > -margin:
                probep[b, p] = True
                for c in range(3):
                    probe_pts[k, c] = world[b, p, c] + radius * nrm[b, p, c]
                k += 1
    return k


@numba.njit(cache=True)
def _scatter(mask, d, n, dist, nrm):
    """dist[mask] = d, nrm[mask] = n, in row-major order of the (B, P) mask (as numpy's dist[mask])."""
    B, P = mask.shape
    r = 0
    for b in range(B):
        for p in range(P):
            if mask[b, p]:
                dist[b, p] = d[r]
                nrm[b, p, 0] = n[r, 0]
                nrm[b, p, 1] = n[r, 1]
                nrm[b, p, 2] = n[r, 2]
                r += 1


@numba.njit(cache=True)
def run_steps(
    step0,
    step1,
    fkind,
    fpar,
    ftable,
    Z,
    PhiT,
    faB,
    G,
    Sv,
    Sw,
    Wq,
    Kk,
    X0,
    R,
    b0,
    alive,
    max_steps,
    dt,
    t_mode,
    t_par,
    diverge_energy,
    qpos,
    qdist,
    move,
    radius,
    buffer,
    energy,
    steps,
    reached,
    diverged,
    t_reach,
    tip_out,
    world,
    Zfree,
    need,
    needp,
    dist,
    nrm,
    probep,
    dist2,
    nrm2,
    probe_pts,
    U_out,
    U_max,
    product_mode,
    implicit,
    lam,
    mu,
    W,
    V,
    betaGT,
    move_gain,
    fsum,
    fmax,
    csteps,
    onsets,
    icprev,
    force_local,
    in_contact,
    ftot,
):
    """Steps step0 .. step1 - 1 of Algorithm 1 for a compiled field and target: exactly the Python
    loop of Engine._run (step_pre, field query of the rows that need it, step_post), without the
    interpreter between them. Returns (next step, finished)."""
    B, P = world.shape[0], world.shape[1]
    for step in range(step0, step1):
        nneed = step_pre(
            Z,
            PhiT,
            faB,
            G,
            Sv,
            Sw,
            Wq,
            Kk,
            X0,
            R,
            b0,
            alive,
            step,
            max_steps,
            dt,
            t_mode,
            t_par,
            diverge_energy,
            qpos,
            qdist,
            move,
            radius,
            buffer,
            energy,
            steps,
            reached,
            diverged,
            t_reach,
            tip_out,
            world,
            Zfree,
            need,
            needp,
            U_out,
            U_max,
            product_mode,
        )
        any_alive = False
        for b in range(B):
            if alive[b]:
                any_alive = True
                break
        if step == max_steps or not any_alive:
            return step, True
        if nneed > 0:
            pts = np.empty((nneed, 3))
            r = 0
            for b in range(B):
                if need[b]:
                    for p in range(P):
                        if needp[b, p]:
                            pts[r, 0] = world[b, p, 0]
                            pts[r, 1] = world[b, p, 1]
                            pts[r, 2] = world[b, p, 2]
                            r += 1
            dflat = np.empty(nneed)
            nflat = np.empty((nneed, 3))
            field_query(fkind, fpar, ftable, pts, dflat, nflat)
            _scatter(needp, dflat, nflat, dist, nrm)
        npr = probe_mask(world, dist, nrm, needp, need, alive, move, radius, buffer, probep, probe_pts)
        if npr > 0:
            d2 = np.empty(npr)
            n2 = np.empty((npr, 3))
            field_query(fkind, fpar, ftable, probe_pts[:npr], d2, n2)
            _scatter(probep, d2, n2, dist2, nrm2)
        step_post(
            implicit,
            lam,
            mu,
            radius,
            buffer,
            Z,
            Zfree,
            G,
            R,
            W,
            V,
            betaGT,
            alive,
            need,
            needp,
            world,
            dist,
            nrm,
            probep,
            dist2,
            nrm2,
            qpos,
            qdist,
            move,
            move_gain,
            fsum,
            fmax,
            csteps,
            onsets,
            icprev,
            dt,
            force_local,
            in_contact,
            ftot,
        )
    return step1, False
