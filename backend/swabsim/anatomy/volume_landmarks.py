"""Landmarks of a real airway, from its label volume (after the septal leaks are closed).

Everything is computed on the voxel mask in index space (left-right, front-back, up-down axes found from
the orientation) and returned in patient LPS mm, as landmark overrides for the import pipeline:

- septum plane: the valley between the two passages (:func:`swabsim.anatomy.volume_septum.septum_midplane`);
- sinuses: air more than ``SINUS_LATERAL_MM`` from the septum's mid-plane in front of the choanae (the
  maxillary sinuses and lateral ethmoid cells), or more than ``SINUS_ABOVE_FLOOR_MM`` above the nasal
  floor (frontal, upper ethmoid and sphenoid); they stay free space in the surface, but no landmark
  uses them and the target is checked to be outside them;
- nostril openings: the openings on the underside of the vestibule: the lowest air of the anterior
  35 mm, per side of the septum, sectioned ``NOSTRIL_ABOVE_MM`` above its lowest voxel, fitted by the
  area moments of the section (normal up, into the nose). They are reported (``nostril_openings``),
  not used as the insertion ellipse: a real nostril opens downward, 7-9 mm below the nasal floor, and
  no straight swab from there runs along the floor;
- nostril ellipses (the insertion start S, ``nostril`` and ``other_nostril``): the coronal section,
  normal to the clinical +x (posterior, along the palate, in the septum plane), at the top of the
  vestibule, i.e. the first section behind the nose tip whose air rises more than
  ``VESTIBULE_ROOF_MM`` above the nasal floor (where the vestibule opens into the cavity above it).
  Its piece of air that reaches the floor (within ``FLOOR_BAND_MM``) is fitted by its area moments;
  the normal is posterior. The importer puts the frame's origin at its centre and cuts the tissue at
  that coronal plane, so everything in front of it (the nose tip, the lower vestibule, the nostril
  opening's front part) is free air: as if the clinician lifted the nose tip to insert along the
  floor. The swab starts inside the vestibule, aimed back along the floor, with its shaft in free air;
- palate: a line through the floor (the lowest air within ``FLOOR_LATERAL_MM`` of the septum) of both
  passages from 25 to 55 mm behind the nose tip; its normal is superior;
- target: from the modelled passage at 40 mm depth and 6 mm above the floor, along the palate line
  backward: the first air-to-tissue crossing behind the choanae (the posterior nasopharyngeal wall); a
  5 x 4 mm patch whose normal is the mask's smoothed gradient (out of the wall into the air).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .readers import ImportRefused
from .volume_septum import septum_midplane

SINUS_LATERAL_MM = 12.0
SINUS_ABOVE_FLOOR_MM = 38.0
NOSTRIL_ABOVE_MM = 1.5
FLOOR_LATERAL_MM = 8.0
TARGET_ABOVE_FLOOR_MM = 6.0
TARGET_SEMI_AXES_MM = (5.0, 4.0)
VESTIBULE_ROOF_MM = 10.0
VESTIBULE_SEARCH_MM = (2.0, 35.0)
FLOOR_BAND_MM = 3.0


HINT_EXAMPLES = {
    "palate_plane": '{"palate_plane": {"point": [x, y, z], "normal": [nx, ny, nz]}}',
    "septum_plane": '{"septum_plane": {"point": [x, y, z], "normal": [nx, ny, nz]}}',
    "nostril": '{"nostril": {"center": [x, y, z], "normal": [nx, ny, nz], "semi_axes": [a, b]}}',
    "target": '{"target": {"center": [x, y, z], "normal": [nx, ny, nz], "semi_axes": [a, b]}}',
}


def landmark_hint(key: str) -> str:
    """How to supply ``key`` by hand (the end of a refusal's one line)."""
    return (
        f"pass {key} with --landmarks '{HINT_EXAMPLES[key]}' (the volume's patient LPS mm, after any "
        "header correction; the landmarks not given are then estimated from the surface)"
    )


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def volume_landmarks(
    mask: np.ndarray, vol, axes: dict, side: str = "right", choana_mm=None, sides=None, septum_mask=None
):
    """(overrides in LPS mm, report) for the mask (array axes as in the file)."""
    lr, ap, si, tip, sgn, sp = (axes[k] for k in ("lr", "ap", "si", "tip", "ap_sign", "sp"))
    perm = (lr, ap, si)
    m = np.moveaxis(mask, perm, (0, 1, 2))
    n0, n1, _n2 = m.shape
    # the septum from both passages, even one that is not part of the modelled airway (septum_mask)
    coef, _ = septum_midplane(mask if septum_mask is None else septum_mask, lr, ap, si, tip, sgn, sp)
    lr_sign = 1 if vol.ijk_to_lps[0, lr] > 0 else -1  # +1: increasing lr index is toward patient left
    si_sign = 1 if vol.ijk_to_lps[2, si] > 0 else -1

    def to_lps(p):  # p in (lr, ap, si) index space
        q = np.zeros(3)
        q[list(perm)] = p
        return vol.to_lps(q)

    def vec_lps(d):
        q = np.zeros(3)
        q[list(perm)] = d
        return _unit(vol.ijk_to_lps[:3, :3] @ q)

    ii, jj, kk = np.nonzero(m)
    depth = (jj - tip) * sgn * sp
    mid = coef[0] + coef[1] * jj + coef[2] * kk
    lat_mm = (ii - mid) * sp * lr_sign  # + toward patient left
    height = kk * si_sign * sp  # mm, + superior
    report: dict = {}

    # the floor and the palate, near the septum, from 25 to 55 mm. Each side of the mid-plane, or,
    # where one cavity is not part of the airway (septum_mask given), each side's own labelled air
    # (P098: the other side of the mid-plane holds only the kept cavity's roof, leaning over the septum)
    own = None
    if septum_mask is not None and sides is not None:
        own = np.moveaxis(sides, perm, (0, 1, 2))[ii, jj, kk]
    fx, fz = [], []
    for s in (-1, 1):
        side_s = (own == s) if own is not None else (s * lat_mm > 0)
        for d0 in np.arange(25.0, 55.0, 2.0):
            sel = (depth >= d0) & (depth < d0 + 2) & side_s & (np.abs(lat_mm) <= FLOOR_LATERAL_MM)
            if sel.sum() >= 5:
                fx.append(d0 + 1.0)
                fz.append(np.quantile(height[sel], 0.02))
    if len(fx) < 6:
        raise ImportRefused(
            f"palate_plane: too few floor points ({len(fx)} of 6) 25-55 mm behind the nose tip to fit "
            f"the palate; {landmark_hint('palate_plane')}"
        )
    slope, icpt = np.polyfit(fx, fz, 1)
    floor_at = lambda d: icpt + slope * d
    report["palate_slope_deg"] = round(float(np.degrees(np.arctan(slope))), 2)

    # choanae: where the passages meet (from the leak report if present, else the first 3 mm of
    # slices where air crosses the mid-plane over a wide area)
    ch = choana_mm
    if ch is None:
        low = height < floor_at(depth) - 10.0
        if not (low & (depth > 30.0)).any():
            raise ImportRefused("landmarks: no pharynx below the nasal floor (the choanae cannot be placed)")
        ch = float(depth[low & (depth > 30.0)].min()) - 6.0
    report["choanae_behind_tip_mm"] = float(ch)

    # sinuses
    floor_h = floor_at(depth)
    sinus = ((np.abs(lat_mm) > SINUS_LATERAL_MM) & (depth < ch)) | (height > floor_h + SINUS_ABOVE_FLOOR_MM)
    report["sinus_voxels"] = int(sinus.sum())
    report["sinus_cm3"] = round(float(sinus.sum() * sp**3 / 1000.0), 2)
    sinus_mask = np.zeros_like(m)
    sinus_mask[ii[sinus], jj[sinus], kk[sinus]] = True

    # nostrils
    marks: dict = {}
    nostrils = {}
    side_of = None
    if sides is not None:
        side_of = np.moveaxis(sides, perm, (0, 1, 2))[ii, jj, kk]
    for which, s in (("right", -1), ("left", 1)):
        mine = (side_of == s) if side_of is not None else (s * lat_mm > 0)
        sel = (depth <= 35.0) & mine & ~sinus
        if sel.sum() < 20:
            continue
        kmin = np.quantile(kk[sel] * si_sign, 0.001) * si_sign
        kcut = kmin + si_sign * NOSTRIL_ABOVE_MM / sp
        ksl = round(kcut)
        sec = m[:, :, ksl].copy()
        jgrid = np.arange(n1)
        dgrid = (jgrid - tip) * sgn * sp
        sec[:, dgrid > 35.0] = False
        ig = np.arange(n0)[:, None]
        midk = coef[0] + coef[1] * jgrid[None, :] + coef[2] * ksl
        if sides is not None:
            sec &= np.moveaxis(sides, perm, (0, 1, 2))[:, :, ksl] == s
        else:
            sec &= (s * (ig - midk) * lr_sign) > 0
        lab, n = ndimage.label(sec)
        if n == 0:
            continue
        big = 1 + int(np.argmax(np.bincount(lab.ravel())[1:]))
        pi, pj = np.nonzero(lab == big)
        pts = np.stack([pi, pj], 1).astype(float)
        c = pts.mean(0)
        cov = np.cov((pts - c).T) + np.eye(2) / 12.0
        lam, vec = np.linalg.eigh(cov)
        semi = 2.0 * np.sqrt(lam) * sp
        centre = to_lps([c[0], c[1], ksl])
        up = vec_lps([0, 0, si_sign])
        dirs = [vec_lps([vec[0, q], vec[1, q], 0]) for q in range(2)]
        nostrils[which] = {
            "center": centre.tolist(),
            "normal": up.tolist(),
            "semi_axes": [float(semi[1]), float(semi[0])],
            "axes": [dirs[1].tolist(), dirs[0].tolist()],
            "area_mm2": float(len(pts) * sp * sp),
            "_ijk": [float(c[0]), float(c[1]), float(ksl)],
        }
    keys = ("center", "normal", "semi_axes", "axes", "area_mm2")
    report["nostril_openings"] = {k: {key: v[key] for key in keys} for k, v in nostrils.items()}
    report["nostril_openings_ijk"] = {k: v["_ijk"] for k, v in nostrils.items()}

    # septum plane (normal from the septum toward the modelled side)
    d_ref, k_ref = 30.0, floor_at(30.0) * si_sign / sp + si_sign * 10.0 / sp
    j_ref = tip + sgn * d_ref / sp
    p_sep = to_lps([coef[0] + coef[1] * j_ref + coef[2] * k_ref, j_ref, k_ref])
    n_sep = vec_lps([1.0, -coef[1], -coef[2]])
    toward = -1 if side == "right" else 1  # patient right is -L
    if n_sep[0] * toward < 0:
        n_sep = -n_sep
    marks["septum_plane"] = {"point": p_sep.tolist(), "normal": n_sep.tolist()}

    # palate plane
    j_p = tip + sgn * 40.0 / sp
    mid_p = coef[0] + coef[1] * j_p + coef[2] * (floor_at(40.0) * si_sign / sp)
    p_pal = to_lps([mid_p, j_p, floor_at(40.0) * si_sign / sp])
    along = vec_lps([0.0, sgn * 1.0, si_sign * slope])  # posterior along the floor
    n_pal = _unit(np.cross(along, n_sep))
    if n_pal[2] < 0:
        n_pal = -n_pal
    marks["palate_plane"] = {"point": p_pal.tolist(), "normal": n_pal.tolist()}

    # nostril ellipses: the coronal section at the top of the vestibule (see the module docstring)
    sides_m = np.moveaxis(sides, perm, (0, 1, 2)) if sides is not None else None
    p_pal_idx = np.array([mid_p, j_p, floor_at(40.0) * si_sign / sp])
    sep_idx = _unit([1.0, -coef[1], -coef[2]])
    along_idx = _unit([0.0, sgn * 1.0, si_sign * slope])
    x_idx = _unit(along_idx - (along_idx @ sep_idx) * sep_idx)  # posterior, in the septum plane
    z_idx = _unit(np.cross(along_idx, sep_idx))
    if z_idx[2] * si_sign < 0:
        z_idx = -z_idx
    y_idx = np.cross(z_idx, x_idx)
    if vec_lps(y_idx)[0] > 0:  # +y is the patient's right (-L), whatever the handedness of the index axes
        y_idx = -y_idx
    t0 = (tip - p_pal_idx[1]) / x_idx[1]
    origin_idx = p_pal_idx + t0 * x_idx  # on the palate plane, at the nose tip's depth
    report["nostril_openings_note"] = (
        "the openings on the underside of the vestibules (axial sections 1.5 mm above their lowest air); "
        "the nostril ellipses are the coronal sections at the top of the vestibules"
    )
    tops = {}
    for which, s in (("right", -1), ("left", 1)):
        if which not in nostrils:
            continue
        e = _vestibule_top(m, sides_m, sinus_mask, s, lr_sign, coef, origin_idx, x_idx, y_idx, z_idx, sp)
        if e is None:
            continue
        q = e.pop("_idx")
        e["center"] = to_lps(q).tolist()
        e["normal"] = vec_lps(x_idx).tolist()
        e["axes"] = [vec_lps(d).tolist() for d in e.pop("_axes_idx")]
        tops[which] = e
    if side not in tops:
        raise ImportRefused(
            f"nostril: no coronal section of the {side} vestibule found (the passage never rises "
            f"{VESTIBULE_ROOF_MM:g} mm above the floor within {VESTIBULE_SEARCH_MM[1]:g} mm of the tip); "
            + landmark_hint("nostril")
        )
    for which, e in tops.items():
        marks["nostril" if which == side else "other_nostril"] = {
            k: e[k] for k in ("center", "normal", "semi_axes", "axes")
        }
    report["nostril_ellipses"] = {
        k: {
            key: v[key]
            for key in ("behind_tip_mm", "area_mm2", "center_above_floor_mm", "height_range_mm", "semi_axes")
        }
        for k, v in tops.items()
    }

    # target: along the floor line, behind the choanae, the first air -> tissue crossing
    s = -1 if side == "right" else 1
    sel = (depth >= 39) & (depth < 41) & (s * lat_mm > 0) & (np.abs(lat_mm) <= FLOOR_LATERAL_MM)
    i0 = float(np.median(ii[sel])) if sel.any() else coef[0] + s * lr_sign * 3.0 / sp
    step = 0.25
    ds = np.arange(40.0, 160.0, step)
    jv = tip + sgn * ds / sp
    run = round(5.0 / step)
    hit = None
    # the modelled passage's line first; if it finds no wall (the passage ends at the side of a narrow
    # pharynx), the same line moved toward the septum's mid-plane (the pharynx is central), 2 mm at a time
    i_mid = coef[0] + coef[1] * (tip + sgn * 60.0 / sp) + coef[2] * (floor_at(60.0) * si_sign / sp)
    shifts = np.linspace(0.0, 1.0, max(2, int(abs(i0 - i_mid) * sp / 2.0) + 2))
    for frac in shifts:
        i_line = i0 + frac * (i_mid - i0)
        kv = (floor_at(40.0) + slope * (ds - 40.0) + TARGET_ABOVE_FLOOR_MM) * si_sign / sp
        iv = np.full_like(ds, i_line)
        q = np.rint(np.stack([iv, jv, kv], 1)).astype(int)
        ok = ((q >= 0) & (q < m.shape)).all(axis=1)
        air = np.zeros(len(ds), bool)
        air[ok] = m[q[ok, 0], q[ok, 1], q[ok, 2]]
        # the wall: an air -> tissue crossing behind the choanae followed by >= 5 mm of tissue
        for n_ in range(1, len(ds) - 1):
            if ds[n_] > ch + 2.0 and air[n_ - 1] and not air[n_] and not air[n_ : n_ + run].any():
                hit = np.array([iv[n_ - 1], jv[n_ - 1], kv[n_ - 1]], float)
                d = float(ds[n_ - 1])
                break
        if hit is not None:
            report["target_line_shift_mm"] = round(float(frac * (i_mid - i0) * sp), 1)
            break
    if hit is None:
        raise ImportRefused(
            "target: no posterior nasopharyngeal wall behind the choanae along the floor line (nor along "
            "it moved to the mid-plane); " + landmark_hint("target")
        )
    report["target_behind_tip_mm"] = round(float(d), 1)
    lo = np.maximum(np.floor(hit).astype(int) - 8, 0)
    hi = np.minimum(np.floor(hit).astype(int) + 9, m.shape)
    sub = ndimage.gaussian_filter(m[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].astype(float), 2.0)
    g = np.array(np.gradient(sub))[:, *(np.floor(hit).astype(int) - lo)]
    normal = vec_lps(g)  # toward the air
    # in voxel index space the gradient is per index; vec_lps maps it with the spacing (isotropic)
    centre = to_lps(hit)
    up = vec_lps([0, 0, si_sign])
    a0 = _unit(up - (up @ normal) * normal)
    a1 = np.cross(normal, a0)
    marks["target"] = {
        "center": centre.tolist(),
        "normal": normal.tolist(),
        "semi_axes": list(TARGET_SEMI_AXES_MM),
        "axes": [a0.tolist(), a1.tolist()],
    }
    q = np.rint(hit).astype(int)
    near = sinus_mask[max(q[0] - 6, 0) : q[0] + 7, max(q[1] - 6, 0) : q[1] + 7, max(q[2] - 6, 0) : q[2] + 7]
    report["target_sinus_voxels_within_3mm"] = int(near.sum())
    report["target_ijk"] = hit.tolist()
    report["floor_passage"] = _floor_passage(
        m,
        np.moveaxis(sides, perm, (0, 1, 2)) if sides is not None else None,
        sinus_mask,
        s,
        tip,
        sgn,
        sp,
        floor_at,
        si_sign,
        tops[side]["behind_tip_mm"],
        ch,
    )
    report["septum_midplane_vox"] = [float(x) for x in coef]
    report["floor"] = {"slope": float(slope), "intercept_mm": float(icpt)}
    return marks, report


def _vestibule_top(m, sides_m, sinus_mask, s, lr_sign, coef, origin_idx, x_idx, y_idx, z_idx, sp):
    """The coronal section (normal ``x_idx``, the clinical +x) of one side at the top of its vestibule.

    Sections every 0.5 mm behind the nose tip (``origin_idx``: the palate plane at the tip's depth);
    the first whose air (that side, no sinus) rises more than ``VESTIBULE_ROOF_MM`` above the floor is
    where the vestibule opens into the cavity. Its piece of air that reaches the floor band (within
    ``FLOOR_BAND_MM`` of the floor; else its largest piece) is fitted by area moments. Index space is
    taken as isotropic (voxel ``sp`` mm), as in the rest of this module. None if no section qualifies."""
    half_w, lo_h, hi_h = 25.0, -20.0, 45.0
    us = np.arange(-half_w, half_w + 1e-9, sp)
    vs = np.arange(lo_h, hi_h + 1e-9, sp)
    U, V = np.meshgrid(us, vs, indexing="ij")
    # centre the window on this side of the septum (its mid-plane at the tip's depth, shifted 8 mm)
    shift = s * lr_sign * 8.0  # mm along +lr index (lr_sign: +1 if +lr is the patient's left)
    base = origin_idx + np.array([shift / sp, 0.0, 0.0])
    base = base - ((base - origin_idx) @ x_idx) * x_idx  # stay in the plane through origin_idx
    shape = np.array(m.shape)

    def section(d):
        c = base + (d / sp) * x_idx
        p = c[None, None, :] + (U[..., None] / sp) * y_idx + (V[..., None] / sp) * z_idx
        q = np.rint(p).astype(np.int64)
        ok = ((q >= 0) & (q < shape)).all(axis=-1)
        out = np.zeros(U.shape, bool)
        qi = q[ok]
        air = m[qi[:, 0], qi[:, 1], qi[:, 2]] & ~sinus_mask[qi[:, 0], qi[:, 1], qi[:, 2]]
        if sides_m is not None:
            air &= sides_m[qi[:, 0], qi[:, 1], qi[:, 2]] == s
        else:
            mid = coef[0] + coef[1] * qi[:, 1] + coef[2] * qi[:, 2]
            air &= (s * (qi[:, 0] - mid) * lr_sign) > 0
        out[ok] = air
        return out, c

    for d in np.arange(VESTIBULE_SEARCH_MM[0], VESTIBULE_SEARCH_MM[1] + 1e-9, 0.5):
        sec, c = section(d)
        if sec.sum() < 10 or V[sec].max() <= VESTIBULE_ROOF_MM:
            continue
        lab, _n = ndimage.label(sec)
        areas = np.bincount(lab.ravel())[1:]
        band = np.unique(lab[sec & (np.abs(V) <= FLOOR_BAND_MM)])
        band = band[band > 0]
        pick = band[np.argmax(areas[band - 1])] if len(band) else 1 + int(np.argmax(areas))
        piece = lab == pick
        pts = np.stack([U[piece], V[piece]], 1)
        cen = pts.mean(0)
        cov = np.cov((pts - cen).T) + np.eye(2) * sp * sp / 12.0
        lam, vec = np.linalg.eigh(cov)
        order = np.argsort(-np.abs(vec[1]))  # axes[0]: the in-plane direction nearest superior
        semi = 2.0 * np.sqrt(lam[order])
        dirs = []
        for q_, col in enumerate(order):
            d_idx = vec[0, col] * y_idx + vec[1, col] * z_idx
            if q_ == 0 and d_idx @ z_idx < 0:
                d_idx = -d_idx
            if q_ == 1 and d_idx @ y_idx < 0:  # +y: the patient's right
                d_idx = -d_idx
            dirs.append(d_idx)
        return {
            "_idx": c + (cen[0] / sp) * y_idx + (cen[1] / sp) * z_idx,
            "_axes_idx": dirs,
            "semi_axes": [float(x) for x in semi],
            "behind_tip_mm": float(d),
            "area_mm2": float(piece.sum() * sp * sp),
            "center_above_floor_mm": round(float(cen[1]), 2),
            "height_range_mm": [float(V[piece].min()), float(V[piece].max())],
        }
    return None


def _floor_passage(m, sides_m, sinus_mask, s, tip, sgn, sp, floor_at, si_sign, d0, d1, above_mm=2.0):
    """The narrowest passage along the floor: in each coronal slice from the nostril ellipse (``d0`` mm
    behind the tip) to the choanae (``d1``), the modelled side's air (no sinus), its local floor (the
    lowest air of the slice), and the widest left-right run of air ``above_mm`` over it; the smallest
    of those widths and its depth, up to 2 mm before the choanae (slices without air of that side
    are counted, not measured). (``floor_at``: the fitted palate line, reported for reference.)"""
    widths, empty = [], 0
    for d in np.arange(d0, d1 - 2.0, 1.0):
        j = round(tip + sgn * d / sp)
        if not (0 <= j < m.shape[1]):
            continue
        sl = m[:, j, :] & ~sinus_mask[:, j, :]
        if sides_m is not None:
            sl &= sides_m[:, j, :] == s
        ks = np.flatnonzero(sl.any(axis=0))
        if len(ks) == 0:  # no air of this side (the label ends before the choanae): not a passage
            empty += 1
            continue
        k_floor = ks.max() if si_sign < 0 else ks.min()
        k = round(k_floor + si_sign * above_mm / sp)
        row = sl[:, k] if 0 <= k < m.shape[2] else np.zeros(m.shape[0], bool)
        best, run = 0, 0
        for x in row:
            run = run + 1 if x else 0
            best = max(best, run)
        widths.append((float(d), best * sp, float(k_floor * si_sign * sp - floor_at(d))))
    if not widths:
        return None
    d_min, w_min, f_min = min(widths, key=lambda t: t[1])
    return {
        "narrowest_width_mm": round(w_min, 2),
        "at_behind_tip_mm": round(d_min, 1),
        "local_floor_minus_palate_line_mm": None if f_min is None else round(f_min, 1),
        "above_floor_mm": above_mm,
        "median_width_mm": round(float(np.median([w for _, w, _ in widths])), 2),
        "slices_without_air": empty,
    }
