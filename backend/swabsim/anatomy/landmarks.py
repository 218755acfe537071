"""Clinical landmarks and the clinical frame of an airway mesh (estimated, with overrides).

Estimation, on a closed airway surface in metres (any position and orientation):

- septum plane: the mirror-symmetry plane of the airway (start: the plane of least variance through
  the area centroid; then an iterative closest-point fit of the mirrored surface to itself);
- anteroposterior axis: the airway's longest extent within the septum plane; posterior is where the
  air crosses the septum plane (the two passages meet in the nasopharynx);
- superior: the way the cavity rises above the level of the nostrils;
- nostrils: the flat caps that close the two anterior openings (or the boundary loops of an open
  mesh, which the pipeline fills), fitted by the area moments of their outline; failing both, the
  passages' anterior-most cross-sections;
- palate: a line fitted to the lowest points of both passages' floors between the valve and the
  choanae; +x is made parallel to it;
- target: where the ray from the nostril centre along +x leaves the airway (the posterior
  nasopharyngeal wall), a patch shrunk until it lies within 1 mm of the wall.

Frame: origin at the modelled nostril's centre, +x posterior parallel to the palate, +z superior,
+y = z x x (the patient's right); medial is -y for the right side, +y for the left.
"""

from __future__ import annotations

import itertools

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from . import meshops

__all__ = ["OVERRIDABLE", "LandmarkError", "ellipse_from_outline", "estimate", "floor_line", "ray_last_hit"]

OVERRIDABLE = ("nostril", "other_nostril", "target", "palate_plane", "septum_plane", "columella", "ala")
MM = 1e-3


class LandmarkError(ValueError):
    """The mesh does not look like a nasal airway in a way that stops landmark estimation."""


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0:
        raise LandmarkError("landmarks: a direction is zero or not finite")
    return v / n


def _area_samples(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    w = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return (a + b + c) / 3.0, w


def _symmetry_plane(pts, w, normal0, iterations: int = 25):
    """Mirror plane (unit normal, offset) of a point cloud, by iterative closest points."""
    tree = cKDTree(pts)
    c = np.average(pts, axis=0, weights=w)
    n = _unit(normal0)
    d = float(n @ c)
    rng = np.random.default_rng(0)
    sel = rng.choice(len(pts), size=min(len(pts), 20000), replace=False, p=w / w.sum())
    p = pts[sel]
    for _ in range(iterations):
        refl = p - 2.0 * ((p @ n) - d)[:, None] * n
        _, j = tree.query(refl)
        q = pts[j]
        diff = p - q
        keep = np.linalg.norm(refl - q, axis=1)
        keep = keep <= np.quantile(keep, 0.8)
        dv = diff[keep]
        # sign-align the pair differences with the current normal, then their principal direction
        s = np.sign(dv @ n)
        dv = dv * np.where(s == 0, 1.0, s)[:, None]
        big = np.linalg.norm(dv, axis=1) > 1e-4
        if big.sum() < 10:
            break
        _, vec = np.linalg.eigh(dv[big].T @ dv[big])
        n_new = vec[:, -1] * np.sign(vec[:, -1] @ n)
        d_new = float(np.median(((p[keep] + q[keep]) / 2.0) @ n_new))
        converged = np.degrees(np.arccos(min(1.0, abs(n_new @ n)))) < 0.01 and abs(d_new - d) < 1e-6
        n, d = n_new, d_new
        if converged:
            break
    return n, d


def ellipse_from_outline(
    points: np.ndarray, inward_hint: np.ndarray, up_hint: np.ndarray, right_hint: np.ndarray
) -> dict:
    """Ellipse dict fitted to a closed planar-ish outline (K, 3) by its area moments.

    normal: the plane normal along ``inward_hint``; axes[0]: the principal axis nearest ``up_hint``
    (pointing up), axes[1]: the other, toward ``right_hint``."""
    pts = np.asarray(points, dtype=float)
    c0 = pts.mean(axis=0)
    _, vec = np.linalg.eigh(np.cov((pts - c0).T))
    n = vec[:, 0]
    if n @ inward_hint < 0:
        n = -n
    e1 = _unit(np.cross(n, vec[:, 2]))
    e2 = np.cross(n, e1)
    uv = np.stack([(pts - c0) @ e1, (pts - c0) @ e2], axis=1)
    area, cen, J = meshops.polygon_area_moments(uv)
    area = abs(area)
    if area <= 0:
        raise LandmarkError("nostril: its outline encloses no area")
    lam, vv = np.linalg.eigh(J)
    semi = 2.0 * np.sqrt(np.maximum(lam, 0.0))
    centre = c0 + cen[0] * e1 + cen[1] * e2
    dirs = [vv[0, k] * e1 + vv[1, k] * e2 for k in range(2)]
    k_up = int(np.argmax([abs(d @ up_hint) for d in dirs]))
    a0 = dirs[k_up] * np.sign(dirs[k_up] @ up_hint or 1.0)
    a1 = dirs[1 - k_up]
    a1 = a1 * np.sign(a1 @ right_hint or 1.0)
    return {
        "center": centre.tolist(),
        "normal": _unit(n).tolist(),
        "axes": [_unit(a0).tolist(), _unit(a1).tolist()],
        "semi_axes": [float(semi[k_up]), float(semi[1 - k_up])],
        "area_m2": float(area),
    }


def ray_last_hit(v, f, origin, direction):
    """Farthest intersection of a ray with the mesh: (point, face id) or (None, -1). Moller-Trumbore."""
    o = np.asarray(origin, float)
    dvec = _unit(direction)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1, e2 = b - a, c - a
    pv = np.cross(dvec, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - a
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    w = (qv @ dvec) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
    if not hit.any():
        return None, -1
    i = np.flatnonzero(hit)[np.argmax(t[hit])]
    return o + t[i] * dvec, int(i)


def _distance_to_mesh(points, v, f, near_faces):
    a, b, c = v[f[near_faces, 0]], v[f[near_faces, 1]], v[f[near_faces, 2]]
    out = []
    for p in points:
        pp = np.broadcast_to(p, a.shape)
        q, _ = meshops.closest_on_triangles(pp, a, b, c)
        out.append(float(np.sqrt(((pp - q) ** 2).sum(axis=1)).min()))
    return np.array(out)


def _facets(v, f, facing=None, min_area: float = 10 * MM * MM):
    """Groups of adjacent coplanar faces (trimesh.facets) of at least ``min_area`` whose outward normal
    is within 60 degrees of ``facing`` (if given), with their areas, normals and outlines."""
    mesh = trimesh.Trimesh(v, f, process=False)
    out = []
    normals = np.asarray(mesh.facets_normal)
    for k, faces in enumerate(mesh.facets):
        area = float(mesh.facets_area[k])
        if area < min_area or (facing is not None and normals[k] @ facing < 0.5):
            continue
        sub = mesh.submesh([faces], append=True, repair=False)
        try:
            loops = meshops.boundary_loops(np.asarray(sub.faces))
        except ValueError:
            continue
        if len(loops) != 1:
            continue
        out.append(
            {
                "area": area,
                "normal": np.asarray(mesh.facets_normal[k]),
                "outline": np.asarray(sub.vertices)[loops[0]],
            }
        )
    return out


def estimate(
    v: np.ndarray,
    f: np.ndarray,
    side: str = "right",
    holes: list[dict] | None = None,
    overrides: dict | None = None,
) -> dict:
    """Landmarks and frame of a closed airway (v, f) in metres, in the input's own coordinates.

    ``holes``: filled openings, each {"outline": (K, 3), "normal": outward (3,)}; they are the first
    choice for the nostrils; the rest are outlets. ``overrides``: landmark dicts (input coordinates)
    that replace estimates. Returns {"rotation" (3, 3), "origin" (3,), "landmarks": {...} in input
    coordinates, "outlets": [...], "notes": [...]}; p_clinical = rotation @ (p - origin)."""
    if side not in ("right", "left"):
        raise LandmarkError("side: must be 'right' or 'left'")
    overrides = dict(overrides or {})
    notes: list[str] = []
    pts, w = _area_samples(v, f)
    c = np.average(pts, axis=0, weights=w)
    cov = np.cov((pts - c).T, aweights=w)
    _, evec = np.linalg.eigh(cov)

    # septum plane
    if "septum_plane" in overrides:
        ns = _unit(overrides["septum_plane"]["normal"])
        ds = float(ns @ np.asarray(overrides["septum_plane"]["point"], float))
    else:
        ns, ds = _symmetry_plane(pts, w, evec[:, 0])
    # anteroposterior axis within the septum plane, posterior where the air crosses the septum
    ap = _unit(evec[:, 2] - (evec[:, 2] @ ns) * ns)
    loops = meshops.plane_section_loops(v, f, ns * ds, ns)
    if loops:
        sizes = [
            abs(meshops.polygon_area_moments(np.stack([(lp - c) @ ap, (lp - c) @ np.cross(ns, ap)], 1))[0])
            for lp in loops
        ]
        crossing = loops[int(np.argmax(sizes))].mean(axis=0)
        if (crossing - c) @ ap < 0:
            ap = -ap
    else:
        notes.append("the passages never meet across the septum plane; anterior/posterior from the PCA sign")
    up = np.cross(ns, ap)
    s_ap = (pts - c) @ ap
    s_up = (pts - c) @ up
    lo, hi = np.quantile(s_ap, [0.0, 1.0])
    front = s_ap <= lo + 0.15 * (hi - lo)
    middle = (s_ap >= lo + 0.3 * (hi - lo)) & (s_ap <= lo + 0.6 * (hi - lo))
    if front.sum() < 10 or middle.sum() < 10:
        raise LandmarkError(
            "landmarks: the mesh is too small or too uneven to find the nostrils and the cavity"
        )
    rise_up = np.quantile(s_up[middle], 0.98) - np.quantile(s_up[front], 0.98)
    rise_down = np.quantile(s_up[front], 0.02) - np.quantile(s_up[middle], 0.02)
    if rise_down > rise_up:
        up = -up
    right = np.cross(up, ap)  # y = z x x: the patient's right
    lateral_sign = np.sign(pts @ ns - ds)  # which side of the septum plane

    # nostrils: filled holes, else flat caps, else anterior sections
    def side_of(point):
        return float((np.asarray(point) @ ns) - ds) * float(ns @ right)  # > 0: patient's right

    cands = []
    for hole in holes or []:
        o = np.asarray(hole["outline"], float)
        cen = o.mean(axis=0)
        if ((cen - c) @ ap) <= lo + 0.25 * (hi - lo) and (np.asarray(hole["normal"]) @ ap) < -0.3:
            cands.append(("hole", hole, o))
    if not cands:
        for fc in _facets(v, f, facing=-ap):
            cen = fc["outline"].mean(axis=0)
            if (
                ((cen - c) @ ap) <= lo + 0.25 * (hi - lo)
                and fc["normal"] @ ap < -0.5
                and fc["area"] >= 10 * MM * MM
            ):
                cands.append(("cap", fc, fc["outline"]))
    nostrils: dict[str, dict] = {}
    for kind, item, outline in sorted(
        cands,
        key=lambda t: (
            -abs(
                meshops.polygon_area_moments(
                    np.stack([(t[2] - t[2].mean(0)) @ up, (t[2] - t[2].mean(0)) @ right], 1)
                )[0]
            )
        ),
    ):
        which = "right" if side_of(outline.mean(axis=0)) > 0 else "left"
        if which not in nostrils:
            e = ellipse_from_outline(outline, ap, up, right)
            e["source"] = kind
            e["_item"] = item
            nostrils[which] = e
    for which in ("right", "left"):
        if which in nostrils:
            continue
        sgn = 1.0 if which == "right" else -1.0
        mine = (lateral_sign * float(ns @ right) * sgn) > 0
        if mine.sum() < 10:
            continue
        x0 = float(np.min(s_ap[mine]))
        for depth in (2 * MM, 4 * MM, 6 * MM):
            secs = meshops.plane_section_loops(v, f, c + (x0 + depth) * ap, ap)
            secs = [sl for sl in secs if side_of(sl.mean(axis=0)) * sgn > 0]
            if secs:
                sec = max(secs, key=len)
                e = ellipse_from_outline(sec, ap, up, right)
                e["source"] = f"anterior section {depth / MM:.0f} mm behind the tip of the passage"
                nostrils[which] = e
                notes.append(
                    f"{which} nostril: no opening or flat cap found; used the passage's anterior section"
                )
                break
    key_mod, key_other = ("right", "left") if side == "right" else ("left", "right")
    if "nostril" not in overrides and key_mod not in nostrils:
        raise LandmarkError(
            f"nostril: could not find the {side} nostril (no anterior opening, cap or section); "
            "pass it with --landmarks '{\"nostril\": {...}}'"
        )
    nostril = overrides.get("nostril") or nostrils[key_mod]
    other = overrides.get("other_nostril") or nostrils.get(key_other)
    used_items = [nostrils[k].get("_item") for k in nostrils]
    outlets = []
    for hole in holes or []:
        if not any(hole is it for it in used_items):
            outlets.append({"ring": np.asarray(hole["outline"], float), "outward": _unit(hole["normal"])})

    # palate: the passages' floors between the valve and the choanae
    if "palate_plane" in overrides:
        npal = _unit(overrides["palate_plane"]["normal"])
        ppal = np.asarray(overrides["palate_plane"]["point"], float)
    else:
        bins = np.linspace(lo + 0.25 * (hi - lo), lo + 0.65 * (hi - lo), 21)
        fx, fz = [], []
        for sgn in (1.0, -1.0):
            mine = (lateral_sign * sgn) > 0
            for b0, b1 in itertools.pairwise(bins):
                m = mine & (s_ap >= b0) & (s_ap < b1)
                if m.sum() >= 5:
                    fx.append(0.5 * (b0 + b1))
                    fz.append(np.quantile(s_up[m], 0.02))
        if len(fx) < 6:
            raise LandmarkError(
                "palate_plane: too few floor points to fit the palate; pass it with --landmarks"
            )
        slope, icpt = np.polyfit(np.array(fx), np.array(fz), 1)
        ang = np.arctan(slope)
        ap_p = _unit(np.cos(ang) * ap + np.sin(ang) * up)
        npal = _unit(np.cross(ns, ap_p))
        if npal @ up < 0:
            npal = -npal
        xm = float(np.mean(fx))
        ppal = c + xm * ap + (icpt + slope * xm) * up
    # the clinical frame
    origin = np.asarray(nostril["center"], float)
    z = _unit(npal - (npal @ ns) * ns)
    x = _unit(np.cross(ns, z))
    if "target" in overrides:
        # posterior: from the nostril toward the given target (the surface's own front-back sign,
        # where the passages cross the septum plane, is wrong on five NasalSeg cases: P044, P060-P062,
        # P099 had their target 90 mm in front of the nostril and the nose cut open behind it)
        back = np.asarray(overrides["target"]["center"], float) - origin
        if x @ back < 0:
            x = -x
        if ap @ x < 0:
            notes.append(
                "front-back: from the nostril toward the given target (the surface's estimate was reversed)"
            )
    elif x @ ap < 0:
        x = -x
    y = np.cross(z, x)
    rot = np.stack([x, y, z])

    # target on the posterior wall
    if "target" in overrides:
        target = overrides["target"]
    else:
        hit, face = ray_last_hit(v, f, origin, x)
        if hit is None:
            raise LandmarkError(
                "target: the ray from the nostril along +x never leaves the airway; "
                "pass the target with --landmarks"
            )
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        cen = v[f].mean(axis=1)
        near = np.flatnonzero(np.linalg.norm(cen - hit, axis=1) < 3 * MM)
        nrm = fn[near].sum(axis=0) if len(near) else fn[face]
        normal = -_unit(nrm)
        a0 = _unit(z - (z @ normal) * normal)
        a1 = np.cross(normal, a0)
        a1 = a1 * np.sign(a1 @ y or 1.0)
        region = np.flatnonzero(np.linalg.norm(cen - hit, axis=1) < 20 * MM)
        semi = np.array([6 * MM, 5 * MM])
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        while True:
            rim = hit + np.outer(semi[0] * np.cos(ang), a0) + np.outer(semi[1] * np.sin(ang), a1)
            if _distance_to_mesh(rim, v, f, region).max() <= 1 * MM or semi.max() <= 3 * MM:
                break
            semi = semi * 0.85
        target = {
            "center": hit.tolist(),
            "normal": normal.tolist(),
            "axes": [a0.tolist(), a1.tolist()],
            "semi_axes": semi.tolist(),
        }
    # columella and ala: the nostril rim points toward and away from the septum
    a1 = np.asarray(nostril["axes"][1], float)
    cen = np.asarray(nostril["center"], float)
    rim_a = cen + nostril["semi_axes"][1] * a1
    rim_b = cen - nostril["semi_axes"][1] * a1
    toward = abs(rim_a @ ns - ds) < abs(rim_b @ ns - ds)
    columella = overrides.get("columella", (rim_a if toward else rim_b).tolist())
    ala = overrides.get("ala", (rim_b if toward else rim_a).tolist())
    septum_n = ns if (origin @ ns - ds) > 0 else -ns  # from the septum toward the modelled side
    septum_point = c - ((c @ ns) - ds) * ns
    septum = overrides.get("septum_plane") or {"point": septum_point.tolist(), "normal": septum_n.tolist()}
    marks = {
        "nostril": {k: val for k, val in nostril.items() if not k.startswith("_")},
        "target": target,
        "palate_plane": {"point": ppal.tolist(), "normal": z.tolist()},
        "septum_plane": septum,
        "columella": list(map(float, columella)),
        "ala": list(map(float, ala)),
    }
    if other is not None:
        marks["other_nostril"] = {k: val for k, val in other.items() if not k.startswith("_")}
    for k in OVERRIDABLE:
        if k in overrides:
            notes.append(f"{k}: given by the landmarks file")
    return {"rotation": rot, "origin": origin, "landmarks": marks, "outlets": outlets, "notes": notes}


def _chord_midpoint(e: dict, z0: float) -> np.ndarray:
    """The middle of the ellipse's chord at height z0 (clinical frame): the point of that chord
    nearest the centre in the ellipse's own metric; on the rim if the ellipse does not reach z0."""
    c = np.asarray(e["center"], float)
    a0, a1 = (np.asarray(x, float) for x in e["axes"])
    s0, s1 = (float(x) for x in e["semi_axes"])
    den = a0[2] ** 2 * s0**2 + a1[2] ** 2 * s1**2
    if den < 1e-30:  # a horizontal ellipse: every point is at its centre's height
        return c
    lam = (z0 - c[2]) / den
    u, w = lam * a0[2] * s0**2, lam * a1[2] * s1**2
    r = float(np.hypot(u / s0, w / s1))
    if r > 1.0:
        u, w = u / r, w / r
    return c + u * a0 + w * a1


def floor_line(metadata: dict, above_floor: float = 2e-3) -> tuple[list[float], list[float]]:
    """The floor line of an anatomy (clinical frame, m): parallel to the palate, ``above_floor`` over
    the nasal floor (the palate plane), from the middle of the nostril ellipse's chord at that height
    to the middle of the target ellipse's chord at that height (clamped to the ellipses' rims): the
    line a clinician follows along the floor of the nose. Returns (start, end)."""
    pal = metadata["palate_plane"]
    z0 = float(np.asarray(pal["point"], float) @ np.asarray(pal["normal"], float)) + float(above_floor)
    return _chord_midpoint(metadata["nostril"], z0).tolist(), _chord_midpoint(metadata["target"], z0).tolist()
