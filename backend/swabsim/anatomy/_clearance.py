"""Instant clearance of a rigid straight swab (the viewer's live feedback).

The swab is a capsule of radius ``radius`` around the segment from ``start`` to the point where the
tip counts as arrived: ``end`` moved back along the line by ``stop_short`` (default: the anatomy's
``reached.tolerance_m``, since the target patch lies on the wall and a tip resting on it touches the
tissue by construction). The clearance is

    min over the segment of (signed distance to tissue) - radius

positive: the swab passes with that much room; negative: its deepest penetration into tissue.

Method, for mesh anatomies: the grid field sampled every ``step`` along the segment finds where the
line comes closest; if it stays clear, one python-fcl capsule-to-BVH distance query gives the exact
gap; if it touches, the exact field (fcl nearest points) is sampled finely around the closest
samples and refined by a parabola.
Analytic anatomies use their closed-form field.
"""

from __future__ import annotations

import time

import numpy as np

from .base import Anatomy
from .registry import get_anatomy

__all__ = ["SWAB_RADIUS", "clearance"]

SWAB_RADIUS = 1e-3


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n, n


def _capsule_distance(exact, a: np.ndarray, b: np.ndarray, radius: float) -> float:
    """fcl distance between the capsule (a, b, radius) and the tissue mesh (<= 0 when they touch)."""
    import fcl  # python-fcl loads on the first capsule query (see the package docstring)

    axis, length = _unit(b - a)
    z = np.array([0.0, 0.0, 1.0])
    c = np.cross(z, axis)
    s, cth = np.linalg.norm(c), float(z @ axis)
    if s < 1e-12:
        rot = np.eye(3) if cth > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = c / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * kx + (1 - cth) * kx @ kx
    obj = fcl.CollisionObject(fcl.Capsule(radius, length), fcl.Transform(rot, 0.5 * (a + b)))
    res = fcl.DistanceResult()
    d = fcl.distance(exact._mesh, obj, fcl.DistanceRequest(), res)
    return float(d)


def clearance(
    anatomy: Anatomy | str,
    start,
    end,
    radius: float = SWAB_RADIUS,
    stop_short: float | None = None,
    step: float = 0.25e-3,
) -> dict:
    """Clearance of the rigid swab from ``start`` toward ``end`` (m, the anatomy's frame); a dict with
    clearance_m, feasible, the closest point and where along the line it is, and how it was found.
    ``anatomy``: an Anatomy or its name."""
    if isinstance(anatomy, str):
        anatomy = get_anatomy(anatomy)
    kinds = anatomy.field_kinds
    fast = anatomy.field("grid" if "grid" in kinds else anatomy.default_field)  # built/loaded once, not timed
    exact = anatomy.field("exact") if "exact" in kinds else None
    t0 = time.perf_counter()
    s = np.asarray(start, dtype=float).reshape(3)
    e = np.asarray(end, dtype=float).reshape(3)
    if not (np.isfinite(s).all() and np.isfinite(e).all()):
        raise ValueError("start: coordinates must be finite")
    if not (0 < radius < 0.01):
        raise ValueError("radius: must be in (0, 10 mm)")
    full = float(np.linalg.norm(e - s))
    if full < 1e-6:
        raise ValueError("end: must differ from start by at least 1 um")
    u = (e - s) / full
    if stop_short is None:
        stop_short = float(anatomy.metadata.get("reached", {}).get("tolerance_m", 2e-3))
    if stop_short < 0:
        raise ValueError("stop_short: must be >= 0")
    length = max(full - stop_short, 0.0)
    stop = s + length * u
    n = max(int(np.ceil(length / step)) + 1, 2)
    ts = np.linspace(0.0, length, n)
    pts = s + ts[:, None] * u
    d, _ = fast.query(pts)
    i = int(np.argmin(d))
    method = "sampled " + ("grid" if "grid" in kinds else anatomy.default_field)
    best_t, best_d = float(ts[i]), float(d[i])
    if exact is not None:
        coarse = best_d - radius
        if coarse > 0.5e-3:  # clearly clear: the capsule query is exact
            gap = _capsule_distance(exact, s, stop, radius)
            if gap > 0:
                best_d, method = gap + radius, "fcl capsule"
        else:  # touching or penetrating: the exact field around the closest samples (batched)
            cands = np.flatnonzero(d <= d[i] + 0.2e-3)
            groups = np.split(cands, np.flatnonzero(np.diff(cands) > 1) + 1)
            groups.sort(key=lambda g: float(d[g].min()))
            centres = [int(g[np.argmin(d[g])]) for g in groups[:3]]
            # the window around a sample: 0.5 mm, wider for deep penetrations (beyond the grid's exact
            # band its minimum along the line may be a little off)
            half = max(2 * step, 0.25 * abs(float(d[i])))
            m = 9 if half <= 2 * step else 17
            fine = np.concatenate(
                [np.linspace(max(ts[j] - half, 0.0), min(ts[j] + half, length), m) for j in centres]
            )
            phi, _ = exact.query(s + fine[:, None] * u)
            refine = []
            for k0 in range(0, len(fine), m):
                k = k0 + int(np.argmin(phi[k0 : k0 + m]))
                if k0 < k < k0 + m - 1:  # parabola through the smallest sample and its neighbours
                    y0, y1, y2 = phi[k - 1], phi[k], phi[k + 1]
                    den = y0 - 2 * y1 + y2
                    if den > 0:
                        refine.append(fine[k] + 0.5 * (fine[k + 1] - fine[k]) * (y0 - y2) / den)
            cand_t = np.concatenate([fine, refine])
            cand_phi = (
                np.concatenate([phi, exact.query(s + np.asarray(refine)[:, None] * u)[0]]) if refine else phi
            )
            k = int(np.argmin(cand_phi))
            best_t, best_d = float(cand_t[k]), float(cand_phi[k])
            method = "exact field near the closest samples"
    c = best_d - radius
    contact = d - radius < 0
    intervals = []
    if contact.any():
        idx = np.flatnonzero(contact)
        for g in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
            intervals.append([float(ts[g[0]]), float(ts[g[-1]])])
    return {
        "anatomy": anatomy.name,
        "clearance_m": float(c),
        "feasible": bool(c >= 0),
        "radius_m": float(radius),
        "start": s.tolist(),
        "end": e.tolist(),
        "stop_short_m": float(stop_short),
        "checked_length_m": float(length),
        "closest_at_m": float(best_t),
        "closest_point": (s + best_t * u).tolist(),
        "contact_intervals_m": intervals,
        "method": method,
        "time_ms": (time.perf_counter() - t0) * 1e3,  # the query, fields already loaded
    }
