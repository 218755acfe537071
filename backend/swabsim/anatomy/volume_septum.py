"""The two nasal passages of a label volume and the septum between them.

- :func:`label_parts`: which labels of a NasalSeg-style selection (one label per nasal cavity and one
  for the nasopharynx) are the right passage, the left passage and the pharynx;
- :func:`wall_between_passages`: where two passage labels touch, a wall one voxel thick;
- :func:`septum_midplane`: the septum's mid-plane, from the valley between the passages (also used by
  :mod:`swabsim.anatomy.volume_landmarks`);
- :func:`close_septal_leaks`: on a single airway label, the small connections of air through the
  septum (segmentation leaks) closed by a watershed of the distance transform.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from skimage.segmentation import watershed

from .readers import ImportRefused

if TYPE_CHECKING:
    from .volume import LabelVolume

__all__ = ["LEAK_MAX_MM2", "close_septal_leaks", "label_parts", "septum_midplane", "wall_between_passages"]

LEAK_MAX_MM2 = 12.0  # a leak is a connection across the septum's mid-plane of at most this area


def label_parts(data: np.ndarray, labels, mask: np.ndarray, vol: LabelVolume) -> dict | None:
    """Which labels of the selection are the right passage, the left passage and the pharynx.

    A label whose centroid lies more than 10 mm behind every other's is the pharynx; the two other
    labels, side by side (centroids more than 6 mm apart left-right), are the right and left passages. None if the selection is not made of such parts (one label, 'all', or other layouts)."""
    if labels == "all" or len(labels) < 2:
        return None
    idx = np.argwhere(mask)
    if len(idx) > 300_000:
        idx = idx[:: len(idx) // 300_000 + 1]
    lab = data[tuple(idx.T)]
    w = vol.to_lps(idx)
    mid_x = 0.5 * (np.quantile(w[:, 0], 0.02) + np.quantile(w[:, 0], 0.98))
    info = {}
    for v in labels:
        sel = lab == v
        if sel.sum() < 0.05 * len(lab):
            continue
        c = w[sel].mean(0)
        info[v] = {"lat": float(c[0] - mid_x), "ap": float(c[1]), "n": int(sel.sum())}
    # the pharynx: a label whose centroid lies more than 10 mm behind every other label's
    pharynx = None
    if len(info) >= 3:
        back = max(info, key=lambda v: info[v]["ap"])
        if all(info[back]["ap"] > d["ap"] + 10.0 for v, d in info.items() if v != back):
            pharynx = back
    rest = [v for v in info if v != pharynx]
    if len(rest) != 2:
        return None
    r, lf = sorted(rest, key=lambda v: info[v]["lat"])
    if info[lf]["lat"] - info[r]["lat"] < 6.0:  # not side by side
        return None
    behind = [pharynx] if pharynx is not None else []
    return {"right": r, "left": lf, "pharynx": behind[0] if len(behind) == 1 else None}


def wall_between_passages(right: np.ndarray, left: np.ndarray, sp: float) -> tuple[np.ndarray, dict]:
    """Where the two passage labels touch (a septum thinner than a voxel), the right label's voxels
    that touch the left (26-neighbours) become tissue: a wall of about one voxel. Returns (the voxels
    set to tissue, report with each touching piece's depth-free size)."""
    touch = right & ndimage.binary_dilation(left, structure=np.ones((3, 3, 3), bool))
    lab, n = ndimage.label(touch, structure=np.ones((3, 3, 3), bool))
    sizes = np.bincount(lab.ravel())[1:] if n else np.zeros(0, int)
    rep = {
        "method": "the right passage's voxels touching the left passage's label (26-neighbours) set to "
        "tissue: a septum one voxel thick where the labels touch",
        "pieces": int(n),
        "walled_voxels": int(touch.sum()),
        "largest_piece_mm2": round(float(sizes.max() * sp * sp), 1) if n else 0.0,
    }
    return touch, rep


def septum_midplane(
    mask: np.ndarray,
    lr_axis: int,
    ap_axis: int,
    si_axis: int,
    tip: int,
    ap_sign: int,
    sp: float,
    depth_mm=(5.0, 55.0),
):
    """The septum's mid-plane as lr = a + b*ap + c*si (voxel units), from the valley between the passages.

    For each coronal slice from ``depth_mm[0]`` to ``depth_mm[1]`` behind the tip and each 4 mm band of
    height, the column counts of air along left-right have two peaks (the passages) and a valley (the
    septum) near the centre; the valleys are fitted by a plane (least squares, trimmed)."""
    m = np.moveaxis(mask, (lr_axis, ap_axis, si_axis), (0, 1, 2))
    n_lr = m.shape[0]
    pts = []
    band = max(2, round(4.0 / sp))
    for d in np.arange(depth_mm[0], depth_mm[1], 2.0):
        j = round(tip + ap_sign * d / sp)
        if not (0 <= j < m.shape[1]):
            continue
        sl = m[:, j, :]
        ks = np.flatnonzero(sl.any(axis=0))
        if len(ks) == 0:
            continue
        for k0 in range(ks.min(), ks.max() + 1, band):
            prof = sl[:, k0 : k0 + band].sum(axis=1).astype(float)
            if prof.sum() < 4 * band:
                continue
            idx = np.flatnonzero(prof)
            lo, hi = idx.min(), idx.max()
            cen = 0.5 * (lo + hi)
            win = round(8.0 / sp)
            a, b = int(max(lo, cen - win)), int(min(hi, cen + win))
            if b - a < 3:
                continue
            seg = ndimage.uniform_filter1d(prof[a : b + 1], 3)
            # the valley must have air on both sides
            i_min = int(np.argmin(seg))
            if (
                seg[:i_min].max(initial=0) > seg[i_min] + 1
                and seg[i_min + 1 :].max(initial=0) > seg[i_min] + 1
            ):
                zero = np.flatnonzero(seg == seg[i_min])
                pts.append((a + zero.mean(), j, k0 + 0.5 * band))
    if len(pts) < 10:
        raise ImportRefused(
            "landmarks: could not find the septum between the two nasal passages; pass septum_plane "
            "with --landmarks"
        )
    p = np.asarray(pts)
    keep = np.ones(len(p), bool)
    for _ in range(3):
        A = np.c_[np.ones(keep.sum()), p[keep, 1], p[keep, 2]]
        coef, *_ = np.linalg.lstsq(A, p[keep, 0], rcond=None)
        res = p[:, 0] - np.c_[np.ones(len(p)), p[:, 1], p[:, 2]] @ coef
        keep = np.abs(res) <= max(2.0, 2.5 * np.std(res[keep]))
    return coef, int(n_lr)


def close_septal_leaks(
    mask: np.ndarray,
    axes: dict,
    max_area_mm2: float = LEAK_MAX_MM2,
    marker_lateral_mm: float = 8.0,
    depth_limit_mm: float = 85.0,
):
    """Close the small connections of air through the septum (segmentation leaks) by morphology.

    ``axes``: {"lr", "ap", "si": array axes; "tip": ap index of the nose tip; "ap_sign": +1 if
    posterior is increasing index; "sp": voxel size mm}. The nasal air from the tip to
    ``depth_limit_mm`` is split into a left and a right part by a watershed of its distance transform,
    flooded from markers more than ``marker_lateral_mm`` either side of the septum's mid-plane (so the
    split follows a deviated septum and runs through the narrowest necks). Where the two parts meet,
    the meeting surface (the watershed line) falls into connected pieces: the large one, behind, is the
    choanae (the passages really meet there); every piece in front of it with a cross-section of at
    most ``max_area_mm2`` is a leak and is set to tissue. Returns (mask, sides, report): ``sides`` is
    an int8 volume, -1 right, +1 left, 0 elsewhere (the passages, for the landmarks)."""
    lr, ap, si, tip, sgn, sp = (axes[k] for k in ("lr", "ap", "si", "tip", "ap_sign", "sp"))
    coef, _ = septum_midplane(mask, lr, ap, si, tip, sgn, sp)
    m = np.moveaxis(mask, (lr, ap, si), (0, 1, 2))
    _n0, n1, _n2 = m.shape
    depth = (np.arange(n1) - tip) * sgn * sp
    jsel = np.flatnonzero((depth >= -1.0) & (depth <= depth_limit_mm))
    j0, j1 = int(jsel.min()), int(jsel.max()) + 1
    idx = np.argwhere(m[:, j0:j1, :])
    lo, hi = idx.min(0), idx.max(0) + 1
    lo[1] += j0
    hi[1] += j0
    sub = m[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    ii, jj, kk = np.meshgrid(
        np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), np.arange(lo[2], hi[2]), indexing="ij"
    )
    lr_world = 1.0 if axes.get("lr_sign", 1) > 0 else -1.0  # +1: index toward patient left
    lat = (ii - (coef[0] + coef[1] * jj + coef[2] * kk)) * sp * lr_world
    dsub = (jj - tip) * sgn * sp
    markers = np.zeros(sub.shape, np.int32)
    front = sub & (dsub <= 0.75 * depth_limit_mm)
    markers[front & (lat > marker_lateral_mm)] = 2  # left
    markers[front & (lat < -marker_lateral_mm)] = 1  # right
    # the vestibules are narrow: seed them too, from the first 6 mm on either side of the columella
    markers[sub & (dsub <= 6.0) & (lat > 1.0)] = 2
    markers[sub & (dsub <= 6.0) & (lat < -1.0)] = 1
    dist = ndimage.distance_transform_edt(sub)
    lab = watershed(-dist, markers, mask=sub, connectivity=3)
    # the meeting surface: voxels of the right part with a left neighbour (26-connected), thickened
    # by the left voxels face-adjacent to it, so that a closed leak is a wall of about 1 mm
    meet = (lab == 1) & ndimage.binary_dilation(lab == 2, structure=np.ones((3, 3, 3), bool))
    meet2 = meet | (
        ndimage.binary_dilation(meet, structure=ndimage.generate_binary_structure(3, 1)) & (lab == 2)
    )
    plab, n = ndimage.label(meet2, structure=np.ones((3, 3, 3), bool))
    closed, kept = [], []
    pieces = []
    if n:
        counts = np.bincount(plab.ravel())[1:]
        objs = ndimage.find_objects(plab)
        for q in range(n):
            sl = objs[q]
            area = float((meet[sl] & (plab[sl] == q + 1)).sum()) * sp * sp
            zz = np.argwhere(plab[sl] == q + 1) + [s_.start for s_ in sl]
            c = zz.mean(0) + lo
            pieces.append(
                {
                    "q": q + 1,
                    "behind_tip_mm": round(float((c[1] - tip) * sgn * sp), 1),
                    "from_mm": round(float((zz[:, 1].min() + lo[1] - tip) * sgn * sp), 1),
                    "to_mm": round(float((zz[:, 1].max() + lo[1] - tip) * sgn * sp), 1),
                    "centre_index": [round(x) for x in c],
                    "voxels": int(counts[q]),
                    "area_mm2": round(area, 2),
                }
            )
    # the choanae: just in front of where the pharynx drops below the nasal floor (the posterior
    # edge of the palate): the first coronal slice with air 10 mm below the floor, minus 6 mm
    si_up = 1 if axes.get("si_sign", 1) > 0 else -1
    hgt = kk * sp * si_up
    nasal = sub & (dsub >= 25.0) & (dsub <= 55.0)
    if nasal.sum() < 50:
        raise ImportRefused("septum: too little air 25-55 mm behind the nose tip to find the nasal floor")
    floor = float(np.quantile(hgt[nasal], 0.01))
    low = sub & (hgt < floor - 10.0) & (dsub > 30.0)
    if not low.any():
        raise ImportRefused(
            "septum: no pharynx below the nasal floor behind the nose (the choanae cannot be placed)"
        )
    choana = float(dsub[low].min()) - 6.0
    wall_to = choana - 2.0
    out = m.copy()
    in_front = dsub < wall_to
    for p in sorted(pieces, key=lambda d: d["behind_tip_mm"]):
        q = p.pop("q")
        if p["from_mm"] >= wall_to:
            continue
        cut = (plab == q) & in_front
        out[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]][cut] = False
        p["closed_voxels"] = int(cut.sum())
        (closed if p["area_mm2"] <= max_area_mm2 else kept).append(p)
    sides = np.zeros(m.shape, np.int8)
    sides[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]][lab == 1] = -1
    sides[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]][lab == 2] = 1
    sides[~out] = 0
    report = {
        "method": "watershed of the distance transform of the nasal air (markers "
        f"> {marker_lateral_mm:g} mm either side of the septum's mid-plane); every piece of the "
        f"left/right meeting surface in front of the choanae set to tissue: 'closed' lists the leaks (at most "
        f"{max_area_mm2:g} mm^2 each), 'contacts' the larger meeting areas also walled off (a septum may "
        "not be crossed anywhere in front of the choanae)",
        "septum_midplane_vox": [float(c) for c in coef],
        "choanae_behind_tip_mm": choana,
        "closed": closed,
        "contacts": kept,
        "septum_wall_to_mm": wall_to,
        "closed_voxels": int(m.sum() - out.sum()),
    }
    return (
        np.moveaxis(out, (0, 1, 2), (lr, ap, si)),
        np.moveaxis(sides, (0, 1, 2), (lr, ap, si)),
        report,
    )
