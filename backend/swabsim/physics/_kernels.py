"""The engine's compiled step loop (numba, compiled once per machine: cache=True): the two halves of a
step (step_pre, step_post), the compiled collision fields, and run_steps, which runs many steps for a
compiled field without the interpreter. Arguments come in the named bundles of _state.py; the contact
solve itself is _contact_solve.py, the mucosa law tissue.py.

One file of about 1000 lines: it is one algorithm, the compiled step of Algorithm 1, whose stages
(kinematics and the free step, the queries, contacts and the tissue state, the early stop) read and
write the same state bundle in one order; the collision fields' compiled queries sit with it because
the loop calls them between its two halves. Split by stage it would spread one step over files that
must change together (a new state field touches every stage)."""

from __future__ import annotations

import numba
import numpy as np

from ._contact_solve import contact_forces, new_work
from ._product import product as _planes_product
from .controllers import (
    C_ABORT,
    C_DAMP,
    C_DWELL,
    C_EAL,
    C_FORCE,
    C_LIMIT,
    C_MASS,
    C_MODE,
    C_RAMP,
    C_REF,
    C_RISE,
    C_SPEED,
    C_STIFF,
    MODE_ADMITTANCE,
    MODE_CONSTANT,
    S_ABORT,
    S_ARRIVE,
    S_DEPTH,
    S_DETECT,
    S_FA,
    S_FG,
    S_FMAX,
    S_VA,
    S_VC_NOW,
    S_VCMD,
    S_VEL,
    S_VPRED,
    S_XC_NOW,
    S_XCMD,
)
from .tissue import LAW_PAPER, contact_width_factor, law_affine, law_update

__all__ = ["FIELD_GRID", "field_query", "grid_query", "probe_mask", "run_steps", "step_post", "step_pre"]

#: escape codes (Stats.escape; SimResult.escape_reason says them in words)
ESCAPE_NONE = 0
ESCAPE_SUPPORT = 1  #: a point went deeper than twice the swab's radius: its whole section inside a wall
ESCAPE_MIDPLANE = 2  #: a point inside tissue crossed the wall's mid-plane (its nearest surface turned round)
ESCAPE_DOMAIN = 3  #: the tip left the collision field's domain after being inside it


@numba.njit(cache=True)
def _csr_dot(indptr, indices, data, x, out):
    """out = A x for a CSR matrix A."""
    for r in range(out.shape[0]):
        acc = 0.0
        for j in range(indptr[r], indptr[r + 1]):
            acc += data[j] * x[indices[j]]
        out[r] = acc


@numba.njit(cache=True)
def _csr_dot3(indptr, indices, data, x1, x2, x3, o1, o2, o3):
    """o_i = A x_i for a CSR matrix A and three vectors, in one pass over A (each sum in _csr_dot's
    order: the same bits)."""
    for r in range(o1.shape[0]):
        a1 = 0.0
        a2 = 0.0
        a3 = 0.0
        for j in range(indptr[r], indptr[r + 1]):
            dj = data[j]
            ij = indices[j]
            a1 += dj * x1[ij]
            a2 += dj * x2[ij]
            a3 += dj * x3[ij]
        o1[r] = a1
        o2[r] = a2
        o3[r] = a3


@numba.njit(cache=True)
def _slopes_squared(indptr, iv, iw, data, x, out):
    """out_r = (Sv x)_r^2 + (Sw x)_r^2 for the slope maps Sv, Sw, which share their pattern and values
    and differ in their columns (the v and w planes): one pass, each sum in _csr_dot's order (the same
    bits as two _csr_dot calls)."""
    for r in range(out.shape[0]):
        av = 0.0
        aw = 0.0
        for j in range(indptr[r], indptr[r + 1]):
            dj = data[j]
            av += dj * x[iv[j]]
            aw += dj * x[iw[j]]
        out[r] = av * av + aw * aw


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


@numba.njit(cache=True)
def grid_tissue(points, table, origin_scaled, inv_h, qmax, ny, nz, thk, mod):
    """Trilinear mucosa thickness and modulus from the node table's columns 4 and 5 (see grid_query;
    points outside the box take the values at the box)."""
    for i in range(points.shape[0]):
        c0 = min(max(points[i, 0] * inv_h - origin_scaled[0], 0.0), qmax[0])
        c1 = min(max(points[i, 1] * inv_h - origin_scaled[1], 0.0), qmax[1])
        c2 = min(max(points[i, 2] * inv_h - origin_scaled[2], 0.0), qmax[2])
        i0, i1, i2 = np.floor(c0), np.floor(c1), np.floor(c2)
        f0, f1, f2 = c0 - i0, c1 - i1, c2 - i2
        base = int(i0) * ny * nz + int(i1) * nz + int(i2)
        a4 = a5 = 0.0
        for di in range(2):
            w0 = f0 if di else 1.0 - f0
            for dj in range(2):
                w1 = f1 if dj else 1.0 - f1
                for dk in range(2):
                    w = w0 * w1 * (f2 if dk else 1.0 - f2)
                    r = base + di * ny * nz + dj * nz + dk
                    a4 += w * table[r, 4]
                    a5 += w * table[r, 5]
        thk[i] = a4
        mod[i] = a5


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
def _tip_in_domain(F, x, y, z):
    """Whether a point is inside the field's domain (the grid's box; analytic fields: everywhere)."""
    if F.kind != FIELD_GRID:
        return True
    inv_h = F.par[6]
    q0 = x * inv_h - F.par[0]
    q1 = y * inv_h - F.par[1]
    q2 = z * inv_h - F.par[2]
    return 0.0 <= q0 <= F.par[3] and 0.0 <= q1 <= F.par[4] and 0.0 <= q2 <= F.par[5]


@numba.njit(cache=True)
def step_pre(M, L, F, run, S, T, step):
    """First half of a step for every alive row: positions, arrival, divergence and domain checks,
    the grasp's force sensor, the arrival detector and the abort check, energy accumulation (Algorithm
    1 line 7), the free step Zfree = Phi z + f_a u with the controller's grasp force f_a (see
    controllers.py), and whether the row's points may be within reach of tissue (field query needed:
    S.needp per point, S.need per row). Returns the number of points to query.

    The constant-force controller adds the precomputed run.faB = F u (as before the controllers);
    the others compute f_a here each step (_grasp_force). A row that reaches the target with a dwell
    (run.ctl[:, C_DWELL] > 0) goes on with its controller and its statistics frozen (the snapshot in
    run.snap is put back when the dwell ends).

    M.G, Sv, Sw, Wq, Kk are CSR triples (indptr, indices, data); Wq is the increment form (see
    Engine). run.t_mode: 0 none, 1 ellipse patch, 2 plane; run.t_par its parameters (see
    Engine._target_spec). F.kind > 0: a compiled field (its domain is checked for the tip)."""
    Z = S.Z
    B = Z.shape[0]
    nq = Z.shape[1] // 2
    P = M.X0.shape[0]
    nQ = M.Sv[0].shape[0] - 1
    disp = np.empty(3 * P)
    sv = np.empty(nQ)
    sw = np.empty(nQ)
    s2 = np.empty(nQ)
    h = np.empty(P)
    kq = np.empty(nq - 1)
    t_par = run.t_par
    nneed = 0
    for b in range(B):
        S.need[b] = False
        for p in range(P):
            S.needp[b, p] = False
        if not S.alive[b]:
            continue
        q = Z[b, :nq]
        _csr_dot(M.G[0], M.G[1], M.G[2], q, disp)
        if M.slopes_shared:
            _slopes_squared(M.Sv[0], M.Sv[1], M.Sw[1], M.Sv[2], q, s2)
        else:
            _csr_dot(M.Sv[0], M.Sv[1], M.Sv[2], q, sv)
            _csr_dot(M.Sw[0], M.Sw[1], M.Sw[2], q, sw)
            for r in range(nQ):
                s2[r] = sv[r] * sv[r] + sw[r] * sw[r]
        # foreshortening h(x_p) = 1/2 int_0^x_p (v'^2 + w'^2): Wq holds the increments between
        # consecutive sample points (at most 6 terms each), summed along the swab
        _csr_dot(M.Wq[0], M.Wq[1], M.Wq[2], s2, h)
        for p in range(1, P):
            h[p] += h[p - 1]
        R = run.R
        b0 = run.b0
        world = S.world
        for p in range(P):
            lx = M.X0[p, 0] + disp[3 * p] - h[p]
            ly = M.X0[p, 1] + disp[3 * p + 1]
            lz = M.X0[p, 2] + disp[3 * p + 2]
            for c in range(3):
                world[b, p, c] = b0[b, c] + lx * R[b, 0, c] + ly * R[b, 1, c] + lz * R[b, 2, c]
        tx, ty, tz = world[b, P - 1, 0], world[b, P - 1, 1], world[b, P - 1, 2]
        T.tip[b, 0], T.tip[b, 1], T.tip[b, 2] = tx, ty, tz
        if F.kind > 0:  # the tip leaving the field's domain after it was inside: out of the anatomy
            inside = _tip_in_domain(F, tx, ty, tz)
            if inside:
                S.tip_in[b] = True
            elif S.tip_in[b] and T.escape[b] == 0:
                T.escape[b] = ESCAPE_DOMAIN
                T.escape_step[b] = step
                for c in range(3):
                    T.escape_at[b, c] = S.world[b, P - 1, c]
        # the grasp's force sensor (E A times the first element's strain, compression > 0), its depth
        # and velocity at the step's start; the arrival detector on the sensor
        cs = run.cs
        fg = -run.ctl[b, C_EAL] * Z[b, 1]
        cs[b, S_FG] = fg
        cs[b, S_DEPTH] = Z[b, 0]
        cs[b, S_VEL] = Z[b, nq]
        cs[b, S_FMAX] = max(cs[b, S_FMAX], fg)
        _detect(run, b, fg, step)
        dwelling = cs[b, S_ARRIVE] >= 0.0
        if dwelling and (step - cs[b, S_ARRIVE] >= run.ctl[b, C_DWELL] or step >= run.max_steps):
            _end_dwell(run, T, b)
            S.alive[b] = False
            continue
        if step > 0 and run.t_mode != 0 and not dwelling:
            rx, ry, rz = tx - t_par[0], ty - t_par[1], tz - t_par[2]
            if run.t_mode == 1:  # ellipse patch: basis rows a0, a1, normal in t_par[3:12]; sa, sb, tol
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
                T.reached[b] = True
                T.t_reach[b] = step * M.dt
                if run.ctl[b, C_DWELL] > 0.0 and step < run.max_steps:
                    _begin_dwell(run, T, b, step)
                    dwelling = True
                else:
                    S.alive[b] = False
                    continue
        abort = run.ctl[b, C_ABORT]
        if abort > 0.0 and fg > abort:  # the safety limit: the robot stops here
            cs[b, S_ABORT] = step
            if dwelling:
                _end_dwell(run, T, b)
            S.alive[b] = False
            continue
        if step >= run.max_steps:  # time limit: the arrival check above was the last thing to do
            continue
        _csr_dot(M.Kk[0], M.Kk[1], M.Kk[2], Z[b, 1:nq], kq)
        u = 0.0
        for j in range(nq - 1):
            u += Z[b, 1 + j] * kq[j]
        u *= 0.5
        S.U_out[b] = u
        if dwelling:  # after the arrival: the statistics are those at arrival; no early stop
            S.rest[b] = 0
            S.stall[b] = 0
            if not (u <= L.diverge_energy):
                _end_dwell(run, T, b)
                S.alive[b] = False
                continue
        else:
            T.U_max[b] = max(T.U_max[b], u)
            if not (u <= L.diverge_energy):  # also catches NaN
                T.diverged[b] = True
                S.alive[b] = False
                continue
            T.energy[b] += M.dt * u
            T.steps[b] += 1
        # field query needed? (distance lower bound: last distance - displacement since)
        margin = L.buffer + 2.0 * S.move[b]
        for p in range(P):
            dx = world[b, p, 0] - S.qpos[b, p, 0]
            dy = world[b, p, 1] - S.qpos[b, p, 1]
            dz = world[b, p, 2] - S.qpos[b, p, 2]
            if S.qdist[b, p] - LIPSCHITZ * np.sqrt(dx * dx + dy * dy + dz * dz) - M.radius < margin:
                S.needp[b, p] = True
                S.need[b] = True
                nneed += 1
    # free step for the alive rows (see free_step), then the grasp force over the step
    free_step(Z, M.product, S.alive, S.Zfree, M.product_chunk)
    for b in range(B):
        if not S.alive[b]:
            continue
        if run.ctl[b, C_MODE] == MODE_CONSTANT:
            run.cs[b, S_FA] = run.ctl[b, C_FORCE]
            for j in range(Z.shape[1]):
                S.Zfree[b, j] += run.faB[b, j]
        else:
            fa = _grasp_force(run, S, b, step, nq, M.dt)
            for j in range(Z.shape[1]):
                S.Zfree[b, j] += fa * run.u0[j]
    return nneed


@numba.njit(cache=True)
def _grasp_force(run, S, b, step, nq, dt):
    """The velocity servo's grasp force over this step (velocity and admittance controllers; equations
    in controllers.py), from the free step S.Zfree[b] = Phi z; updates run.cs[b]. Restarts the early
    stop's rest count when the force or the controller's state changed (see controllers.py)."""
    ctl, cs = run.ctl, run.cs
    t1 = (step + 1) * dt
    va = cs[b, S_VA]
    if ctl[b, C_MODE] == MODE_ADMITTANCE:
        m = ctl[b, C_MASS]
        va = (m * va - dt * (cs[b, S_FG] + ctl[b, C_STIFF] * (cs[b, S_DEPTH] - ctl[b, C_REF]))) / (
            m + ctl[b, C_DAMP] * dt
        )
        vc = va
    else:
        ramp = ctl[b, C_RAMP]
        vc = ctl[b, C_SPEED] * (min(1.0, t1 / ramp) if ramp > 0.0 else 1.0)
    lim = ctl[b, C_LIMIT]
    # what the last step's contact forces did to the base velocity (0 in free air): the velocity
    # reached minus the one the servo's force gave the free step; taken to act again over this step
    dv = S.Z[b, nq] - cs[b, S_VPRED] if step > 0 else 0.0
    fa = min(max((vc - S.Zfree[b, nq] - dv) / run.u0[nq], -lim), lim)
    cs[b, S_VPRED] = S.Zfree[b, nq] + fa * run.u0[nq]
    if fa != cs[b, S_FA] or vc != cs[b, S_VCMD] or va != cs[b, S_VA]:
        S.rest[b] = 0
        S.stall[b] = 0
        S.xref[b] = -np.inf
    vprev = cs[b, S_VCMD] if step > 0 else 0.0
    xprev = cs[b, S_XCMD] if step > 0 else 0.0
    cs[b, S_VC_NOW] = vprev
    cs[b, S_XC_NOW] = xprev
    cs[b, S_XCMD] = xprev + 0.5 * dt * (vprev + vc)
    cs[b, S_FA] = fa
    cs[b, S_VCMD] = vc
    cs[b, S_VA] = va
    return fa


@numba.njit(cache=True)
def _detect(run, b, fg, step):
    """The arrival detector (controllers.py): fires at the first step where the sensor's minimum over
    the last W steps (this one included) exceeds its mean over the W steps before by detect_rise.
    run.fhist[b] is the ring of the last 2 W readings (W = its width / 2)."""
    W2 = run.fhist.shape[1]
    W = W2 // 2
    run.fhist[b, step % W2] = fg
    if step < W2 or run.cs[b, S_DETECT] >= 0.0:
        return
    old = 0.0
    lo = fg
    for j in range(W):
        old += run.fhist[b, (step - W2 + 1 + j) % W2]
        lo = min(lo, run.fhist[b, (step - W + 1 + j) % W2])
    if lo - old / W >= run.ctl[b, C_RISE]:
        run.cs[b, S_DETECT] = step


@numba.njit(cache=True)
def _begin_dwell(run, T, b, step):
    """Freeze the row's statistics at its arrival (run.snap) for the dwell after it."""
    sn = run.snap
    run.cs[b, S_ARRIVE] = step
    sn[b, 0] = T.csteps[b]
    sn[b, 1] = T.fsum[b]
    sn[b, 2] = T.fmax[b]
    sn[b, 3] = T.onsets[b]
    sn[b, 4] = T.max_depth[b]
    sn[b, 5] = T.escape[b]
    sn[b, 6] = T.escape_step[b]
    for c in range(3):
        sn[b, 7 + c] = T.tip[b, c]
        sn[b, 10 + c] = T.escape_at[b, c]


@numba.njit(cache=True)
def _end_dwell(run, T, b):
    """Put the statistics at arrival back (what step_post counted during the dwell is dropped)."""
    sn = run.snap
    T.csteps[b] = np.int64(sn[b, 0])
    T.fsum[b] = sn[b, 1]
    T.fmax[b] = sn[b, 2]
    T.onsets[b] = np.int64(sn[b, 3])
    T.max_depth[b] = sn[b, 4]
    T.escape[b] = np.int64(sn[b, 5])
    T.escape_step[b] = np.int64(sn[b, 6])
    for c in range(3):
        T.tip[b, c] = sn[b, 7 + c]
        T.escape_at[b, c] = sn[b, 10 + c]
    run.cs[b, S_ARRIVE] = -1.0


@numba.njit(cache=True)
def _slot_law(L, patch0, radius, h_map, E_map, tu, te, d0):
    """The mucosa law's end-of-step coefficients (A, c, support depth, support stiffness, stop depth,
    stop stiffness, escape depth) of a slot at depth d0 now with tissue state (tu, te) and map values
    (h_map, E_map), for a sample point of patch patch0 (tissue.py): the patch is the cylinder's contact
    width on the foundation at the slot's present compression; the support from min(h, stop), the
    stop at L.stop_depth. Scalars in, scalars out: a kernel call that takes the state's tuple of
    arrays pays a reference count on each (measured 400 ns a call, against a few ns)."""
    h = L.h_override if L.h_override > 0.0 else h_map
    E = L.E_override if L.E_override > 0.0 else E_map
    patch = patch0 * contact_width_factor(max(d0, tu), radius)
    kinf = E * patch / h
    k1 = kinf * (1.0 / L.phi - 1.0)
    A, c = law_affine(kinf, k1, L.g, L.eps, tu, te)
    stop = L.stop_depth
    if L.stop_past_layer >= 0.0:  # the map's layer (capped at half the tissue's half-thickness)
        stop = max(stop, h + L.stop_past_layer)
    esc = L.escape_depth + (stop - L.stop_depth) if stop > L.stop_depth else L.escape_depth
    stop = max(stop, d0 - L.stop_recovery)  # a point found past the stop is let out gently
    return A, c, min(h, stop), L.ks_scale * patch, stop, L.kb_scale * patch, esc


MEMORY_COS = 0.866  #: cos MEMORY_ANGLE (30 degrees): a queried normal turned further names another face
MEMORY_OPPOSITE = -0.5  #: turned by more than 120 degrees: the wall across a passage (the probe's)


@numba.njit(cache=True)
def _mem_depth(S, b, p, radius):
    """Depth of point p of row b into the tangent plane of the face it remembers."""
    s = S.mem_dist[b, p]
    for c in range(3):
        s += S.mem_nrm[b, p, c] * (S.world[b, p, c] - S.mem_pos[b, p, c])
    return radius - s


@numba.njit(cache=True)
def _swap_slots(S, b, i, j):
    """Exchange the tissue state and map values of slots i and j of row b."""
    S.tu[b, i], S.tu[b, j] = S.tu[b, j], S.tu[b, i]
    S.te[b, i], S.te[b, j] = S.te[b, j], S.te[b, i]
    S.thk[b, i], S.thk[b, j] = S.thk[b, j], S.thk[b, i]
    S.mod[b, i], S.mod[b, j] = S.mod[b, j], S.mod[b, i]


@numba.njit(cache=True)
def _remember(S, b, p, P, radius, margin, deep, mucosa):
    """Point p of row b was queried again (S.dist, S.nrm new; S.qdist, S.qnrm, S.qpos its last query):
    keep, drop or take up the face it remembers (see step_post)."""
    q = 2 * P + p
    if S.mem[b, p]:
        far = 0.0
        for c in range(3):
            far += (S.world[b, p, c] - S.mem_pos[b, p, c]) ** 2
        if _mem_depth(S, b, p, radius) < -margin or far > radius * radius:
            S.mem[b, p] = False  # clear of that face, or gone from where it was
            S.tu[b, q], S.te[b, q] = 0.0, 0.0
    if not np.isfinite(S.qdist[b, p]) or radius - S.qdist[b, p] <= deep:
        return  # the last query was not pressed deep into a face: nothing to remember
    dot = 0.0
    for c in range(3):
        dot += S.nrm[b, p, c] * S.qnrm[b, p, c]
    if dot >= MEMORY_COS or dot < MEMORY_OPPOSITE:
        return  # the same face; or the wall across a slit, which the probe holds (probe_mask)
    back = False  # the new nearest face is the remembered one
    if S.mem[b, p]:
        dm = 0.0
        for c in range(3):
            dm += S.nrm[b, p, c] * S.mem_nrm[b, p, c]
        back = dm >= MEMORY_COS
    if mucosa:
        if back:
            _swap_slots(S, b, p, q)  # slot p takes the remembered face's state, the memory the face left
        else:
            S.tu[b, q], S.te[b, q] = S.tu[b, p], S.te[b, p]
            S.thk[b, q], S.mod[b, q] = S.thk[b, p], S.mod[b, p]
            S.tu[b, p], S.te[b, p] = 0.0, 0.0
    S.mem[b, p] = True
    S.mem_dist[b, p] = S.qdist[b, p]
    for c in range(3):
        S.mem_pos[b, p, c] = S.qpos[b, p, c]
        S.mem_nrm[b, p, c] = S.qnrm[b, p, c]


@numba.njit(cache=True)
def step_post(M, L, run, S, T, step, cw):
    """Second half of a step: contact forces from the queried points (S.dist, S.nrm valid where
    S.needp; a point not queried is provably more than the margin clear of tissue), added to Zfree;
    the tissue's internal variables, compression and escape checks; statistics; Z <- Zfree for alive
    rows; the rest test of the early stop. cw: the contact solve's scratch (_contact_solve.new_work for
    3 P slots), allocated by the caller once for many steps.

    Where S.probep, the far side of a point's sphere (world + r n) was queried too (dist2, nrm2): a
    second constraint of depth -dist2 along that probe's normal, the opposite wall of a passage
    narrower than the swab (see probe_mask).

    Where L.memory, a third constraint per point: the wall face it has just left. The distance field
    names only a sphere's nearest face; in a corner or a pocket (two faces at an angle, as where the
    tip meets the end of the nasal valve's slit) the nearest face alternates from step to step, and
    each step's solve, seeing one face, pushes the sphere into the other (measured on the CBCT case: a
    period-2 oscillation of the tip between the two faces, its centre then inside the wall). So when a
    point pressed deeper than L.memory_depth into a face (half the radius; the paper's law on
    the phantoms never presses that deep, so its results keep their bits) finds its queried normal
    turned by more than MEMORY_ANGLE from its last query's, the face it left is kept as a constraint, its tangent plane at the last query (depth r - (d0 + n0 . (x - x0))), until
    the point is clear of that plane by the margin or has moved r away from where it was; if the new
    nearest face is the remembered one, the two swap (with the tissue states of their slots)."""
    Z, Zfree = S.Z, S.Zfree
    B = Z.shape[0]
    P = S.world.shape[1]
    nq = Z.shape[1] // 2
    radius = M.radius
    R = run.R
    dposf = np.empty(3 * P)
    vnowf = np.empty(3 * P)
    vfreef = np.empty(3 * P)
    dq = np.empty(nq)
    S2 = 3 * P  # constraint slots: p (nearest wall), P + p (the wall across), 2P + p (the face left)
    depth = np.empty((1, S2))
    nl = np.empty((1, S2, 3))
    dpos = np.empty((1, S2, 3))
    vnow = np.empty((1, S2, 3))
    vfree = np.empty((1, S2, 3))
    cand = np.zeros((1, S2), np.bool_)
    out = np.zeros((1, S2, 3))
    LA = np.zeros((1, S2))
    LC = np.zeros((1, S2))
    LH = np.ones((1, S2))
    LK = np.zeros((1, S2))
    LH2 = np.full((1, S2), np.inf)
    LB = np.zeros((1, S2))
    LE = np.full((1, S2), L.escape_depth)  # per slot: the escape depth (the mucosa law's behind its stop)
    kstop = L.kb_scale * np.max(M.patch)  # the paper law's stop stiffness (its spring has no patch)
    gout = np.zeros((1, S2))
    capped = np.zeros(1, np.int64)
    pt = np.empty(S2, np.int64)
    mucosa = L.code != LAW_PAPER
    for p in range(P):
        pt[p] = p
        pt[P + p] = p
        pt[2 * P + p] = p
    for b in range(B):
        S.ftot[b] = 0.0
        for p in range(P):
            S.in_contact[b, p] = False
            S.force_local[b, p, 0] = 0.0
            S.force_local[b, p, 1] = 0.0
            S.force_local[b, p, 2] = 0.0
        if not S.alive[b]:
            continue
        capped[0] = 0
        solved = False
        if S.need[b]:
            margin = L.buffer + 2.0 * S.move[b]
            near = False
            for p in range(P):
                if not S.needp[b, p]:
                    if S.mem[b, p]:  # not queried: clear of tissue by the margin, the face too
                        S.mem[b, p] = False
                        S.tu[b, 2 * P + p], S.te[b, 2 * P + p] = 0.0, 0.0
                    continue
                # a centre inside tissue whose nearest surface turned: with L.memory it keeps the face
                # it went in by (the distance field inside a wall names the nearest surface, which
                # past a thin wall's mid-plane is the far one); without, across the mid-plane it escaped
                if S.qdist[b, p] < 0.0 and np.isfinite(S.qdist[b, p]):
                    dot = 0.0
                    for c in range(3):
                        dot += S.nrm[b, p, c] * S.qnrm[b, p, c]
                    if L.memory and dot < MEMORY_COS:
                        ext = S.qdist[b, p]
                        for c in range(3):
                            ext += S.qnrm[b, p, c] * (S.world[b, p, c] - S.qpos[b, p, c])
                        S.dist[b, p] = ext
                        for c in range(3):
                            S.nrm[b, p, c] = S.qnrm[b, p, c]
                    elif dot < -0.5 and T.escape[b] == 0:
                        T.escape[b] = ESCAPE_MIDPLANE
                        T.escape_step[b] = step
                        for c in range(3):
                            T.escape_at[b, c] = S.world[b, p, c]
                # (the call only where it can act: a kernel call with the state's tuple is not free)
                if L.memory and (
                    S.mem[b, p] or (np.isfinite(S.qdist[b, p]) and radius - S.qdist[b, p] > L.memory_depth)
                ):
                    _remember(S, b, p, P, radius, margin, L.memory_depth, mucosa)
                d_now = radius - S.dist[b, p]
                S.qdist[b, p] = S.dist[b, p]
                for c in range(3):
                    S.qpos[b, p, c] = S.world[b, p, c]
                    S.qnrm[b, p, c] = S.nrm[b, p, c]
                if d_now > -margin:
                    near = True
            if near:
                for j in range(nq):
                    dq[j] = Zfree[b, j] - Z[b, j]
                _csr_dot3(M.G[0], M.G[1], M.G[2], dq, Z[b, nq:], Zfree[b, nq:], dposf, vnowf, vfreef)
                anyc = False
                for sl in range(S2):
                    p = pt[sl]
                    if sl < P:
                        ok = S.needp[b, p]
                        dd = radius - S.dist[b, p] if ok else -np.inf
                    elif sl < 2 * P:
                        ok = S.probep[b, p]
                        dd = -S.dist2[b, p] if ok else -np.inf
                    else:
                        ok = S.mem[b, p]
                        if ok and S.probep[b, p]:  # the probe holds that face already
                            dup = 0.0
                            for c in range(3):
                                dup += S.nrm2[b, p, c] * S.mem_nrm[b, p, c]
                            ok = dup < MEMORY_COS
                        dd = _mem_depth(S, b, p, radius) if ok else -np.inf
                    if not ok:
                        depth[0, sl] = -np.inf
                        cand[0, sl] = False
                        continue
                    depth[0, sl] = dd
                    for c in range(3):
                        if sl < P:
                            nl[0, sl, c] = (
                                S.nrm[b, p, 0] * R[b, c, 0]
                                + S.nrm[b, p, 1] * R[b, c, 1]
                                + S.nrm[b, p, 2] * R[b, c, 2]
                            )
                        elif sl >= 2 * P:
                            nl[0, sl, c] = (
                                S.mem_nrm[b, p, 0] * R[b, c, 0]
                                + S.mem_nrm[b, p, 1] * R[b, c, 1]
                                + S.mem_nrm[b, p, 2] * R[b, c, 2]
                            )
                        else:
                            nl[0, sl, c] = (
                                S.nrm2[b, p, 0] * R[b, c, 0]
                                + S.nrm2[b, p, 1] * R[b, c, 1]
                                + S.nrm2[b, p, 2] * R[b, c, 2]
                            )
                        dpos[0, sl, c] = dposf[3 * p + c]
                        vnow[0, sl, c] = vnowf[3 * p + c]
                        vfree[0, sl, c] = vfreef[3 * p + c]
                    pred = depth[0, sl] - (
                        dpos[0, sl, 0] * nl[0, sl, 0]
                        + dpos[0, sl, 1] * nl[0, sl, 1]
                        + dpos[0, sl, 2] * nl[0, sl, 2]
                    )
                    cand[0, sl] = depth[0, sl] > 0.0 or (
                        M.implicit and (pred > 0.0 or depth[0, sl] > -margin)
                    )
                    if mucosa and cand[0, sl]:
                        (
                            LA[0, sl], LC[0, sl], LH[0, sl], LK[0, sl], LH2[0, sl], LB[0, sl], LE[0, sl]
                        ) = _slot_law(
                            L, M.patch[p], radius, S.thk[b, sl], S.mod[b, sl], S.tu[b, sl], S.te[b, sl],
                            depth[0, sl],
                        )  # fmt: skip
                    anyc = anyc or cand[0, sl]
                if anyc:
                    contact_forces(
                        M.implicit, L.lam, M.mu, depth, nl, dpos, vnow, vfree, M.W, M.Wb, M.V, cand, out, pt,
                        L.code, LA, LC, LH, LK, LH2, LB, L.stop_depth, L.stop_recovery, kstop, gout, capped, cw,
                    )  # fmt: skip
                    solved = True
                    # compression the tissue holds at the end of the step (closed slots, the solved
                    # depth); past the swab's radius its axis would be inside the wall
                    for sl in range(S2):
                        if not cand[0, sl]:
                            continue
                        fn = (
                            out[0, sl, 0] * nl[0, sl, 0]
                            + out[0, sl, 1] * nl[0, sl, 1]
                            + out[0, sl, 2] * nl[0, sl, 2]
                        )
                        if fn <= 0.0:
                            continue
                        g = gout[0, sl] if M.implicit else depth[0, sl]
                        T.max_depth[b] = max(T.max_depth[b], g)
                        if g > LE[0, sl] and T.escape[b] == 0:
                            T.escape[b] = ESCAPE_SUPPORT
                            T.escape_step[b] = step
                            for c in range(3):
                                T.escape_at[b, c] = S.world[b, pt[sl], c]
                    for p in range(P):
                        q = 2 * P + p
                        if not (cand[0, p] or cand[0, P + p] or cand[0, q]):
                            continue  # no constraint: contact_forces left its slots at 0
                        fx = out[0, p, 0] + out[0, P + p, 0] + out[0, q, 0]
                        fy = out[0, p, 1] + out[0, P + p, 1] + out[0, q, 1]
                        fz = out[0, p, 2] + out[0, P + p, 2] + out[0, q, 2]
                        mag = 0.0
                        for sl in (p, P + p, q):
                            if cand[0, sl]:  # (a slot without a constraint adds sqrt(0) = 0)
                                mag += np.sqrt(out[0, sl, 0] ** 2 + out[0, sl, 1] ** 2 + out[0, sl, 2] ** 2)
                        if mag == 0.0:
                            continue
                        S.in_contact[b, p] = True
                        S.ftot[b] += mag
                        S.force_local[b, p, 0] = fx
                        S.force_local[b, p, 1] = fy
                        S.force_local[b, p, 2] = fz
                        zr = Zfree[b]
                        g0 = M.betaGT[3 * p]
                        g1 = M.betaGT[3 * p + 1]
                        g2 = M.betaGT[3 * p + 2]
                        for j in range(zr.shape[0]):
                            zr[j] += g0[j] * fx + g1[j] * fy + g2[j] * fz
        relaxed = True
        settled = True  # every slot's creep left under its present load below the stall's advance
        if mucosa:  # the layer's internal variables over the step (tissue.law_update)
            for sl in range(S2):
                u0, e0 = S.tu[b, sl], S.te[b, sl]
                closed = False
                u1 = 0.0
                if solved and cand[0, sl]:
                    u1 = gout[0, sl]
                    f = LA[0, sl] * u1 + LC[0, sl]
                    if u1 > LH[0, sl]:
                        f += LK[0, sl] * (u1 - LH[0, sl])
                    if u1 > LH2[0, sl]:
                        f += LB[0, sl] * (u1 - LH2[0, sl])
                    closed = f > 0.0
                if not closed and e0 == 0.0:
                    S.tu[b, sl] = 0.0  # recovered (the free recovery reaches 0 by underflow)
                    continue
                un, en = law_update(closed, u1, u0, e0, L.g, L.eps, L.phi, L.eps_free)
                if not closed and en < 1e-15:  # recovered to below a femtometre
                    un, en = 0.0, 0.0
                S.tu[b, sl], S.te[b, sl] = un, en
                if abs(un - en) > 1e-3 * abs(un) + 1e-12:
                    relaxed = False
                if abs(un - en) * L.creep_gain > L.stall_advance:
                    settled = False
        # statistics and state update
        anyc_row = False
        changed = False
        for p in range(P):
            if S.in_contact[b, p]:
                anyc_row = True
                if not S.icprev[b, p]:
                    T.onsets[b] += 1
            if S.in_contact[b, p] != S.icprev[b, p]:
                changed = True
            S.icprev[b, p] = S.in_contact[b, p]
        if anyc_row:
            T.csteps[b] += 1
            T.fsum[b] += S.ftot[b] * M.dt
            T.fmax[b] = max(T.fmax[b], S.ftot[b])
        mv = 0.0
        for j in range(nq):
            d = abs(Zfree[b, j] - Z[b, j])
            mv = max(mv, d)
            Z[b, j] = Zfree[b, j]
        vmax = 0.0
        for j in range(nq, 2 * nq):
            Z[b, j] = Zfree[b, j]
            vmax = max(vmax, abs(Z[b, j]))
        S.move[b] = mv * M.move_gain
        if T.escape[b] != 0:  # an escaped run ends there (it has left the airway): statistics up to now
            S.alive[b] = False
            continue
        # early stop: a row at rest (every sample point still to rounding: the friction holds; the
        # contact set unchanged; the tissue relaxed) under a constant push in a stationary field is at a
        # fixed point of the step map and stays there: it cannot arrive. (Whether a contact's friction
        # alone is at its Coulomb limit says nothing here: each is capped against its own point's
        # velocity, so several contacts sharing the load all show capped while the swab stands still.)
        if L.rest_steps > 0:
            still = (
                S.move[b] <= L.rest_move and vmax * M.move_gain * M.dt <= L.rest_move and not changed
                and relaxed
            )  # fmt: skip
            S.rest[b] = S.rest[b] + 1 if still else 0
            if S.rest[b] >= L.rest_steps and step + 1 < run.max_steps:
                # the steps it would still have run, at the state it rests in
                left = run.max_steps - T.steps[b]
                T.energy[b] += M.dt * S.U_out[b] * left
                if anyc_row:
                    T.csteps[b] += left
                    T.fsum[b] += S.ftot[b] * M.dt * left
                T.steps[b] += left
                T.stopped[b] = step + 1
                S.alive[b] = False
                continue
        # stall stop: the grasp has not gone stall_advance past its furthest for stall_steps steps with
        # the tissue settled (the swab may still vibrate where it is wedged; see simulate.STALL_*): it
        # is taken not to arrive, and its statistics are carried on to the time limit at their means
        # over the stall. Settled: under its present force each slot of the standard linear solid
        # would creep on by (1 / phi - 1) |u - e| (its relaxed compression f / k_inf less u); that must
        # be below stall_advance, so the tissue cannot still let the swab on by more than the stall
        # allows. (The rest stop asks more: |u - e| within 0.1 % of u.)
        x0 = Z[b, 0]
        if x0 > S.xref[b] + L.stall_advance or not settled:
            S.xref[b] = x0
            S.stall[b] = 0
            if L.stall_steps > 0:  # the window's start, for the carried-on means (only when it can stop)
                S.st_energy[b] = T.energy[b]
                S.st_fsum[b] = T.fsum[b]
                S.st_csteps[b] = T.csteps[b]
        else:
            S.stall[b] += 1
            T.stall_max[b] = max(T.stall_max[b], S.stall[b])
        if (
            L.stall_steps > 0 and S.stall[b] >= L.stall_steps and step + 1 < run.max_steps
            and run.cs[b, S_ARRIVE] < 0.0
        ):  # (not while it dwells after its arrival)  # fmt: skip
            left = run.max_steps - T.steps[b]
            w = S.stall[b]
            T.energy[b] += (T.energy[b] - S.st_energy[b]) / w * left
            T.fsum[b] += (T.fsum[b] - S.st_fsum[b]) / w * left
            T.csteps[b] += ((T.csteps[b] - S.st_csteps[b]) * left) // w
            T.steps[b] += left
            T.stalled[b] = step + 1
            S.alive[b] = False


@numba.njit(cache=True)
def field_tissue(F, L, points, thk, mod):
    """Mucosa thickness and modulus at points (the grid's map columns 4, 5 where it has them, else the
    run's defaults for this field)."""
    n = points.shape[0]
    if F.kind == FIELD_GRID and F.table.shape[1] >= 6:
        grid_tissue(points, F.table, F.par[0:3], F.par[6], F.par[3:6], int(F.par[7]), int(F.par[8]), thk, mod)
        return
    for i in range(n):
        thk[i] = L.h_default
        mod[i] = L.E_default


@numba.njit(cache=True)
def _surface(pts, d, n):
    """The nearest tissue surface point of each point: x - d n (the layer is read where it is pressed)."""
    out = np.empty_like(pts)
    for i in range(pts.shape[0]):
        for c in range(3):
            out[i, c] = pts[i, c] - d[i] * n[i, c]
    return out


@numba.njit(cache=True)
def _scatter_tissue(mask, thk, mod, sthk, smod, off):
    """sthk[b, off + p] = thk[r] for the mask's points in row-major order."""
    B, P = mask.shape
    r = 0
    for b in range(B):
        for p in range(P):
            if mask[b, p]:
                sthk[b, off + p] = thk[r]
                smod[b, off + p] = mod[r]
                r += 1


@numba.njit(cache=True)
def query_points(S, nneed):
    """The points of S.needp in row-major order, (nneed, 3)."""
    B, P = S.needp.shape
    pts = np.empty((nneed, 3))
    r = 0
    for b in range(B):
        if S.need[b]:
            for p in range(P):
                if S.needp[b, p]:
                    pts[r, 0] = S.world[b, p, 0]
                    pts[r, 1] = S.world[b, p, 1]
                    pts[r, 2] = S.world[b, p, 2]
                    r += 1
    return pts


@numba.njit(cache=True)
def run_steps(M, L, F, run, S, T, step0, step1):
    """Steps step0 .. step1 - 1 of Algorithm 1 for a compiled field and target: step_pre, the field
    query of the points that need it (and of the probes), step_post. Returns (next step, finished).
    Fields without a compiled query run the same three stages from Python (Engine._run)."""
    mucosa = L.code != LAW_PAPER
    P = S.world.shape[1]
    cw = new_work(3 * P)  # the contact solve's scratch (step_post)
    for step in range(step0, step1):
        nneed = step_pre(M, L, F, run, S, T, step)
        any_alive = False
        for b in range(S.alive.shape[0]):
            if S.alive[b]:
                any_alive = True
                break
        if step == run.max_steps or not any_alive:
            return step, True
        if nneed > 0:
            pts = query_points(S, nneed)
            dflat = np.empty(nneed)
            nflat = np.empty((nneed, 3))
            field_query(F.kind, F.par, F.table, pts, dflat, nflat)
            _scatter(S.needp, dflat, nflat, S.dist, S.nrm)
            if mucosa:
                tk = np.empty(nneed)
                md = np.empty(nneed)
                field_tissue(F, L, _surface(pts, dflat, nflat), tk, md)
                _scatter_tissue(S.needp, tk, md, S.thk, S.mod, 0)
        npr = probe_mask(
            S.world,
            S.dist,
            S.nrm,
            S.needp,
            S.need,
            S.alive,
            S.move,
            M.radius,
            L.buffer,
            S.probep,
            S.probe_pts,
        )
        if npr > 0:
            d2 = np.empty(npr)
            n2 = np.empty((npr, 3))
            field_query(F.kind, F.par, F.table, S.probe_pts[:npr], d2, n2)
            _scatter(S.probep, d2, n2, S.dist2, S.nrm2)
            if mucosa:
                tk = np.empty(npr)
                md = np.empty(npr)
                field_tissue(F, L, _surface(S.probe_pts[:npr], d2, n2), tk, md)
                _scatter_tissue(S.probep, tk, md, S.thk, S.mod, P)
        step_post(M, L, run, S, T, step, cw)
    return step1, False
