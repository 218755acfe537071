"""Compiled (numba) inner loops of the signed-distance grid build (:mod:`swabsim.anatomy.sdf`).

They replace the vectorised numpy candidate lists (millions of (node, triangle) pairs held in
memory) by plain loops with the same geometry: the exact closest point on a triangle (Ericson,
Real-Time Collision Detection 5.1.5, in float64), the shell scan per triangle, the propagated
closest points and the band sweeps. Compiled once per machine (cache=True)."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["closest_point", "propagate", "refine_band", "shell_scan"]


@numba.njit(cache=True, inline="always", error_model="numpy")
def closest_point(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point (qx, qy, qz) on the triangle (a, b, c) to p (Ericson 5.1.5, sequential form)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    den = va + vb + vc
    if den == 0.0:  # a degenerate triangle: any of its points
        return ax, ay, az
    v = vb / den
    w = vc / den
    return ax + v * abx + w * acx, ay + v * aby + w * acy, az + v * abz + w * acz


@numba.njit(cache=True, error_model="numpy")
def shell_scan(tri, fn, origin, shape, h, best_d, best_t):
    """For every node within ``h`` of a triangle: the nearest triangle and its distance.

    ``tri`` (F, 3, 3), ``fn`` (F, 3) unit normals; ``best_d`` (N,) starts at inf and ``best_t`` (N,)
    at -1 (flat node ids, C order over ``shape``). Per triangle, the nodes of its bounding box grown
    by h are visited in columns along the normal's dominant axis, only those within h of its plane
    (a degenerate triangle: its whole box), and the exact distance decides."""
    ny, nz = shape[1], shape[2]
    nyz = ny * nz
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    idx = np.empty(3, np.int64)
    for t in range(tri.shape[0]):
        ax, ay, az = tri[t, 0, 0], tri[t, 0, 1], tri[t, 0, 2]
        bx, by, bz = tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2]
        cx, cy, cz = tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2]
        empty = False
        for k in range(3):
            mn = min(tri[t, 0, k], tri[t, 1, k], tri[t, 2, k])
            mx = max(tri[t, 0, k], tri[t, 1, k], tri[t, 2, k])
            lo[k] = max(math.ceil((mn - h - origin[k]) / h), 0)
            hi[k] = min(math.floor((mx + h - origin[k]) / h), shape[k] - 1)
            if hi[k] < lo[k]:
                empty = True
        if empty:
            continue
        n0, n1, n2 = fn[t, 0], fn[t, 1], fn[t, 2]
        dom = 0
        if abs(n1) > abs(n0):
            dom = 1
        if abs(n2) > abs(fn[t, dom]):
            dom = 2
        ua = (dom + 1) % 3
        wa = (dom + 2) % 3
        nd = fn[t, dom]
        column = abs(nd) > 1e-6
        for iu in range(lo[ua], hi[ua] + 1):
            pu = origin[ua] + h * iu
            for iw in range(lo[wa], hi[wa] + 1):
                pw = origin[wa] + h * iw
                k0, k1 = lo[dom], hi[dom]
                if column:
                    a_d = tri[t, 0, dom]
                    xd = a_d - (fn[t, ua] * (pu - tri[t, 0, ua]) + fn[t, wa] * (pw - tri[t, 0, wa])) / nd
                    half = h / abs(nd)
                    k0 = max(k0, math.ceil((xd - half - origin[dom]) / h))
                    k1 = min(k1, math.floor((xd + half - origin[dom]) / h))
                for kd in range(k0, k1 + 1):
                    idx[dom] = kd
                    idx[ua] = iu
                    idx[wa] = iw
                    px = origin[0] + h * idx[0]
                    py = origin[1] + h * idx[1]
                    pz = origin[2] + h * idx[2]
                    qx, qy, qz = closest_point(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
                    d = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
                    if d <= h:
                        node = idx[0] * nyz + idx[1] * nz + idx[2]
                        if d < best_d[node]:
                            best_d[node] = d
                            best_t[node] = t
    return 0


@numba.njit(cache=True, error_model="numpy")
def propagate(is_shell, near_sid, s_q, region_sign, labels, origin, shape, h, limit, values, normals, inband):
    """Off the shell: distance and normal from the closest point of the nearest shell node.

    Writes ``values`` (sign * distance), ``normals`` (unit, from that point, signed) for every
    off-shell node, and ``inband`` where the propagated distance is at most ``limit``."""
    ny, nz = shape[1], shape[2]
    for n in range(is_shell.shape[0]):
        if is_shell[n]:
            continue
        i = n // (ny * nz)
        j = (n // nz) % ny
        k = n % nz
        px = origin[0] + h * i
        py = origin[1] + h * j
        pz = origin[2] + h * k
        s = near_sid[n]
        rx, ry, rz = px - s_q[s, 0], py - s_q[s, 1], pz - s_q[s, 2]
        d = math.sqrt(rx * rx + ry * ry + rz * rz)
        sg = region_sign[labels[n]]
        values[n] = sg * d
        normals[n, 0] = sg * rx / d
        normals[n, 1] = sg * ry / d
        normals[n, 2] = sg * rz / d
        inband[n] = d <= limit
    return 0


@numba.njit(cache=True, error_model="numpy")
def refine_band(ids, source, shape, origin, h, tri, sign, values, normals, new_best, skip_same, todo):
    """One sweep over band nodes ``ids``: the exact nearest of the candidate triangles ``source`` of
    the node and of its six neighbours (a neighbour off the grid: the node itself; negative ids are
    no candidate). With ``skip_same``, a node whose seven candidates agree keeps its own
    (``todo`` False). Writes ``values``, ``normals`` and ``new_best`` (per entry of ``ids``)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    nyz = ny * nz
    cand = np.empty(7, np.int64)
    for r in range(ids.shape[0]):
        n = ids[r]
        i = n // nyz
        j = (n // nz) % ny
        k = n % nz
        cand[0] = source[n]
        cand[1] = source[n + nyz] if i + 1 < nx else source[n]
        cand[2] = source[n - nyz] if i > 0 else source[n]
        cand[3] = source[n + nz] if j + 1 < ny else source[n]
        cand[4] = source[n - nz] if j > 0 else source[n]
        cand[5] = source[n + 1] if k + 1 < nz else source[n]
        cand[6] = source[n - 1] if k > 0 else source[n]
        if skip_same:
            same = True
            for c in range(1, 7):
                if cand[c] != cand[0]:
                    same = False
                    break
            if same:
                todo[r] = False
                new_best[r] = cand[0]
                continue
        px = origin[0] + h * i
        py = origin[1] + h * j
        pz = origin[2] + h * k
        best = np.inf
        bt = -1
        bqx = bqy = bqz = 0.0
        for c in range(7):
            t = cand[c]
            if t < 0:
                continue
            dup = False
            for c2 in range(c):
                if cand[c2] == t:
                    dup = True
                    break
            if dup:
                continue
            qx, qy, qz = closest_point(
                px,
                py,
                pz,
                tri[t, 0, 0],
                tri[t, 0, 1],
                tri[t, 0, 2],
                tri[t, 1, 0],
                tri[t, 1, 1],
                tri[t, 1, 2],
                tri[t, 2, 0],
                tri[t, 2, 1],
                tri[t, 2, 2],
            )
            d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
            if d2 < best:
                best = d2
                bt = t
                bqx, bqy, bqz = qx, qy, qz
        todo[r] = True
        if bt < 0:
            new_best[r] = cand[0]
            continue
        d = math.sqrt(best)
        sg = sign[r]
        values[n] = sg * d
        normals[n, 0] = sg * (px - bqx) / d
        normals[n, 1] = sg * (py - bqy) / d
        normals[n, 2] = sg * (pz - bqz) / d
        new_best[r] = bt
    return 0
