"""Label volumes (NIfTI .nii/.nii.gz, NRRD .nrrd) as airway surfaces for the import pipeline.

``read_volume(path, label=1)`` reads the volume with its spacing, orientation and origin (NIfTI: the
sform/qform affine, RAS world; NRRD: ``space``, ``space directions`` and ``space origin``, LPS or
RAS), converts every voxel index to patient LPS millimetres, selects the label (``label="all"``: every
non-zero voxel), and then, on the voxel mask:

1. checks it: 3-D, an integer label image (a float image with non-integer values is refused), sane
   spacing (0.05-5 mm), at most ``MAX_VOXELS`` voxels, the label present and not empty;
2. drops specks (connected pieces under ``SPECK_VOXELS``) and keeps the largest piece;
3. closes septal leaks (:func:`close_septal_leaks`): the nasal air is split into a right and a left
   part by a watershed of its distance transform; where the parts meet in front of the choanae the
   meeting surface is set to tissue, and each piece is reported (position behind the nose tip,
   voxels, area; at most ``LEAK_MAX_MM2``: a leak, larger: a contact, walled off too);
4. marks field-of-view cuts: a face of the label's bounding box where the label is cut flat (at least
   ``CUT_MIN_MM2`` of air in its last slice) at the bottom is left open, so that the importer keeps it
   as a free outlet (the open pharynx); other flat cuts are closed (tissue);
5. marching cubes (scikit-image) at the voxel size, Taubin smoothing (volume preserving, trimesh),
   decimation to the face budget (manifold3d ``simplify``), in LPS mm (``source['units'] = 'mm'``).

The landmarks for real anatomy come from the volume too (:mod:`swabsim.anatomy.volume_landmarks`),
computed on the nasal airway without the sinuses, and passed to the pipeline as overrides in the same
LPS mm coordinates (``source['landmarks']``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from .importer import ImportRefused, SurfaceInput, register_reader

__all__ = [
    "MAX_VOXELS",
    "LabelVolume",
    "close_septal_leaks",
    "load_volume",
    "mask_of",
    "read_volume",
    "surface_of_mask",
]

log = logging.getLogger(__name__)

MAX_VOXELS = 400_000_000
SPACING_RANGE_MM = (0.05, 5.0)
SPECK_VOXELS = 64
CUT_MIN_MM2 = 20.0
DEFAULT_FACE_BUDGET = 250_000
LEAK_MAX_MM2 = 12.0  # a leak is a connection across the septum's mid-plane of at most this area


@dataclass
class LabelVolume:
    data: np.ndarray  # (I, J, K) integer labels
    ijk_to_lps: np.ndarray  # (4, 4): LPS mm = ijk_to_lps @ [i, j, k, 1]
    source: dict = field(default_factory=dict)

    @property
    def spacing(self) -> np.ndarray:
        return np.linalg.norm(self.ijk_to_lps[:3, :3], axis=0)

    def to_lps(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, float)
        return ijk @ self.ijk_to_lps[:3, :3].T + self.ijk_to_lps[:3, 3]


# ----------------------------------------------------------------------------------------------
# reading


def _nifti(path: Path) -> LabelVolume:
    import nibabel as nib

    try:
        img = nib.load(str(path))
        hdr_dtype = img.get_data_dtype()
        shape = img.shape
    except Exception as exc:  # noqa: BLE001
        raise ImportRefused(
            f"file: {path.name} is not a readable NIfTI image ({type(exc).__name__}: {exc})"[:300]
        ) from None
    _check_shape(path, shape)
    ras = np.asarray(img.affine, float)
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ras
    try:
        data = np.asarray(img.dataobj)
    except Exception as exc:  # noqa: BLE001
        raise ImportRefused(
            f"file: {path.name}: the image data cannot be read ({type(exc).__name__})"
        ) from None
    return LabelVolume(
        data,
        lps,
        {
            "format": "nifti",
            "dtype": str(hdr_dtype),
            "orientation": "".join(nib.aff2axcodes(ras)),
            "world": "RAS",
        },
    )


def _nrrd(path: Path) -> LabelVolume:
    import nrrd

    try:
        hdr = nrrd.read_header(str(path))
    except Exception as exc:  # noqa: BLE001
        raise ImportRefused(
            f"file: {path.name} is not a readable NRRD image ({type(exc).__name__}: {exc})"[:300]
        ) from None
    _check_shape(path, tuple(int(s) for s in hdr.get("sizes", ())))
    try:
        data, hdr = nrrd.read(str(path))
    except Exception as exc:  # noqa: BLE001
        raise ImportRefused(
            f"file: {path.name}: the NRRD data cannot be read ({type(exc).__name__})"
        ) from None
    space = str(hdr.get("space", "left-posterior-superior")).lower()
    dirs = hdr.get("space directions")
    if dirs is None:
        sp = hdr.get("spacings", [1.0] * data.ndim)
        dirs = np.diag(np.asarray(sp, float)[:3])
    dirs = np.asarray([d for d in dirs if d is not None and np.all(np.isfinite(np.asarray(d, float)))], float)
    if dirs.shape != (3, 3):
        raise ImportRefused(f"file: {path.name}: 'space directions' must give three 3-D axes")
    origin = np.asarray(hdr.get("space origin", np.zeros(3)), float)
    m = np.eye(4)
    m[:3, :3] = dirs.T  # columns: the axis of i, j, k
    m[:3, 3] = origin
    flips = {
        "left-posterior-superior": (1, 1, 1),
        "lps": (1, 1, 1),
        "right-anterior-superior": (-1, -1, 1),
        "ras": (-1, -1, 1),
        "left-anterior-superior": (1, -1, 1),
        "las": (1, -1, 1),
    }
    if space not in flips:
        raise ImportRefused(f"file: {path.name}: NRRD space {space!r} is not supported (LPS, RAS or LAS)")
    m = np.diag([*flips[space], 1.0]) @ m
    return LabelVolume(np.asarray(data), m, {"format": "nrrd", "dtype": str(data.dtype), "world": space})


def _check_shape(path: Path, shape) -> None:
    shape = tuple(int(s) for s in shape)
    while len(shape) > 3 and shape[-1] == 1:
        shape = shape[:-1]
    if len(shape) != 3:
        raise ImportRefused(
            f"file: {path.name} is a {len(shape)}-D image {shape}; a label volume must be 3-D"
        )
    n = int(np.prod(shape, dtype=np.int64))
    if n > MAX_VOXELS:
        raise ImportRefused(
            f"file: {path.name} has {n:,} voxels {shape}, over the limit of {MAX_VOXELS:,}; crop or "
            "resample it first"
        )


def load_volume(path) -> LabelVolume:
    """Read a label volume and check its grid (3-D, size, spacing); LPS mm geometry."""
    path = Path(path)
    name = path.name.lower()
    vol = _nrrd(path) if name.endswith(".nrrd") else _nifti(path)
    data = vol.data
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise ImportRefused(
            f"file: {path.name} is a {data.ndim}-D image {data.shape}; a label volume must be 3-D"
        )
    vol.data = data
    sp = vol.spacing
    if not np.isfinite(vol.ijk_to_lps).all() or not (
        (sp >= SPACING_RANGE_MM[0]).all() and (sp <= SPACING_RANGE_MM[1]).all()
    ):
        raise ImportRefused(
            f"file: {path.name}: voxel spacing {', '.join(f'{s:g}' for s in sp)} mm is absurd for a "
            f"CT or MRI segmentation (expected {SPACING_RANGE_MM[0]:g}-{SPACING_RANGE_MM[1]:g} mm); "
            "fix the header's spacing"
        )
    rot = vol.ijk_to_lps[:3, :3] / sp
    if abs(abs(np.linalg.det(rot)) - 1.0) > 1e-3:
        raise ImportRefused(f"file: {path.name}: the voxel axes are not orthogonal (sheared grid)")
    if data.dtype.kind == "f":
        finite = np.isfinite(data)
        if not finite.all() or not np.all(np.mod(data[data != 0], 1.0) == 0):
            raise ImportRefused(
                f"file: {path.name} is a {data.dtype} intensity image (non-integer values), not a label "
                "volume; export the segmentation (labels 0, 1, 2, ...) instead"
            )
    elif data.dtype.kind not in "iub":
        raise ImportRefused(f"file: {path.name}: voxel type {data.dtype} is not a label type")
    vol.source["shape"] = list(data.shape)
    vol.source["spacing_mm"] = [float(s) for s in sp]
    vol.source["ijk_to_lps"] = vol.ijk_to_lps.tolist()
    return vol


def mask_of(vol: LabelVolume, label="1", name: str = "") -> np.ndarray:
    """Boolean mask of ``label`` (an integer, or "all": every non-zero voxel)."""
    data = vol.data
    if str(label).lower() == "all":
        mask = data != 0
        what = "any non-zero label"
    else:
        try:
            lab = int(label)
        except (TypeError, ValueError):
            raise ImportRefused(f"label: {label!r} is not an integer or 'all'") from None
        mask = data == lab
        what = f"label {lab}"
        if not mask.any():
            present = np.unique(data)
            present = [int(x) for x in present[present != 0][:20]]
            raise ImportRefused(
                f"label: {name or 'the volume'} has no voxel of label {lab}; labels present: "
                f"{present or 'none (all background)'}; pass --label N or --label all"
            )
    if not mask.any():
        raise ImportRefused(f"label: the mask of {what} is empty (the volume is all background)")
    return mask


# ----------------------------------------------------------------------------------------------
# septal leaks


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
    band = max(2, int(round(4.0 / sp)))
    for d in np.arange(depth_mm[0], depth_mm[1], 2.0):
        j = int(round(tip + ap_sign * d / sp))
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
            win = int(round(8.0 / sp))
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
    from skimage.segmentation import watershed

    lr, ap, si, tip, sgn, sp = (axes[k] for k in ("lr", "ap", "si", "tip", "ap_sign", "sp"))
    coef, _ = septum_midplane(mask, lr, ap, si, tip, sgn, sp)
    m = np.moveaxis(mask, (lr, ap, si), (0, 1, 2))
    n0, n1, n2 = m.shape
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
                    "centre_index": [int(round(x)) for x in c],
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


# ----------------------------------------------------------------------------------------------
# surface


def _largest(mask: np.ndarray) -> tuple[np.ndarray, dict]:
    """The largest 26-connected piece (labelled within the mask's bounding box only)."""
    if not mask.any():
        raise ImportRefused("label: the mask is empty")
    box = ndimage.find_objects(mask.astype(np.uint8))[0]
    lab, n = ndimage.label(mask[box], structure=np.ones((3, 3, 3), bool))
    counts = np.bincount(lab.ravel())
    counts[0] = 0
    big = int(np.argmax(counts))
    out = np.zeros_like(mask, dtype=bool)
    out[box] = lab == big
    return out, {"pieces": int(n), "dropped_voxels": int(mask.sum() - counts[big])}


def anatomical_axes(vol: LabelVolume) -> dict:
    """Which array axis is left-right, anterior-posterior, inferior-superior, and their signs in LPS."""
    rot = vol.ijk_to_lps[:3, :3] / vol.spacing
    out = {}
    for world, key in ((0, "lr"), (1, "ap"), (2, "si")):
        ax = int(np.argmax(np.abs(rot[world])))
        out[key] = ax
        out[key + "_sign"] = int(np.sign(rot[world, ax]))  # +1: index increases toward L / P / S
    if len({out["lr"], out["ap"], out["si"]}) != 3:
        raise ImportRefused(
            "file: the voxel axes are too oblique to tell left-right, front-back and up-down apart"
        )
    return out


def surface_of_mask(
    mask: np.ndarray,
    ijk_to_lps: np.ndarray,
    open_faces=(),
    face_budget: int = DEFAULT_FACE_BUDGET,
    smooth_iterations: int = 10,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Marching cubes of the mask, Taubin smoothing, decimation to ``face_budget``, then each
    bounding-box face in ``open_faces`` ((axis, 'lo'|'hi')) cut open by a plane one voxel inside it
    (the importer keeps such an opening as a free outlet); vertices in LPS mm."""
    import trimesh
    from skimage.measure import marching_cubes

    from . import meshops

    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0) + 1
    crop = np.pad(mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]], 1)
    t0 = time.perf_counter()
    verts, faces, _, _ = marching_cubes(crop.astype(np.float32), level=0.5, allow_degenerate=False)
    info = {"marching_cubes_faces": int(len(faces)), "marching_cubes_s": round(time.perf_counter() - t0, 2)}
    verts = verts - 1 + lo
    lab = meshops.components(faces, len(verts))
    cnt = np.bincount(lab)
    info["mesh_specks_dropped"] = int(len(cnt) - 1)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.update_faces(lab == int(np.argmax(cnt)))
    mesh.remove_unreferenced_vertices()
    t0 = time.perf_counter()
    trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=smooth_iterations)
    info["smooth_s"] = round(time.perf_counter() - t0, 2)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if len(f) > face_budget:
        v, f = _decimate(v, f, face_budget, info)
    for axis, end in open_faces:
        normal = np.zeros(3)
        normal[axis] = 1.0 if end == "lo" else -1.0
        origin = np.zeros(3)
        origin[axis] = lo[axis] + 1.0 if end == "lo" else hi[axis] - 2.0
        # drop the faces with a vertex beyond the plane (the opening's rim stays within a voxel of it)
        side = (v - origin) @ normal
        keep = (side[f] >= 0).all(axis=1)
        f = f[keep]
        used = np.unique(f)
        remap = np.full(len(v), -1, np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
        info.setdefault("opened", []).append({"axis": int(axis), "end": end, "index": float(origin[axis])})
    v = _separate_coincident(v, f, info)
    v = v @ ijk_to_lps[:3, :3].T + ijk_to_lps[:3, 3]
    if np.linalg.det(ijk_to_lps[:3, :3]) < 0:
        f = f[:, ::-1]
    info["faces"] = int(len(f))
    return v, np.ascontiguousarray(f, dtype=np.int64), info


def _separate_coincident(v, f, info):
    """Distinct vertices at one position (pinches of marching cubes, where two sheets of air touch
    at a voxel corner) are moved 1e-4 voxel apart along their own normals, so that the importer's
    vertex merge does not join the sheets into a non-manifold edge."""
    from . import meshops

    q = np.round(v * 1e6)
    _, _, inv, cnt = meshops.unique_rows(q)
    dup = np.flatnonzero(cnt[inv] > 1)
    info["separated_pinch_vertices"] = int(len(dup))
    if len(dup) == 0:
        return v
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, f[:, c], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    v = v.copy()
    v[dup] -= 1e-4 * vn[dup]
    return v


def _decimate(v, f, budget, info):
    from . import meshops

    t0 = time.perf_counter()
    if meshops.signed_volume(v, f) < 0:
        f = f[:, ::-1]
    man = meshops.to_manifold(v, f)
    # one simplification of the full mesh at a tolerance guessed from the face ratio (about 0.17
    # voxel halves a marching-cubes surface), raised by 25 % until the budget is met
    tol = float(np.clip(0.17 * (len(f) / (1.7 * budget)) ** 0.5, 0.02, 1.0))
    out = man.simplify(tol)
    while out.num_tri() > budget and tol < 1.0:
        tol *= 1.25
        out = man.simplify(tol)
    v2, f2 = meshops.from_manifold(out)
    info["decimate_s"] = round(time.perf_counter() - t0, 2)
    info["decimate_tolerance_vox"] = round(tol, 3)
    return v2, f2


# ----------------------------------------------------------------------------------------------
# the reader


def read_volume(
    path,
    label="1",
    face_budget: int = DEFAULT_FACE_BUDGET,
    close_leaks: bool = True,
    side: str = "right",
    **_options,
) -> SurfaceInput:
    """Reader for the import pipeline: the label's surface in LPS mm, with the volume's landmarks."""
    from .volume_landmarks import volume_landmarks

    path = Path(path)
    t0 = time.perf_counter()
    vol = load_volume(path)
    mask = mask_of(vol, label, path.name)
    sp = float(vol.spacing.min())
    mask, piece_info = _largest(mask)
    rep: dict = {"label": str(label), "voxels": int(mask.sum()), **piece_info}
    if rep["voxels"] < 1000:
        raise ImportRefused(
            f"label: the mask has only {rep['voxels']} voxels ({rep['voxels'] * sp**3:.3g} mm^3); "
            "no nasal airway is that small"
        )
    ax = anatomical_axes(vol)
    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0)
    # the nose tip: the most anterior slice of air (anterior = decreasing P)
    a = ax["ap"]
    tip = int(lo[a] if ax["ap_sign"] > 0 else hi[a])
    axes = {
        "lr": ax["lr"],
        "ap": a,
        "si": ax["si"],
        "tip": tip,
        "ap_sign": ax["ap_sign"],
        "sp": sp,
        "lr_sign": ax["lr_sign"],
        "si_sign": ax["si_sign"],
    }
    sides = None
    if close_leaks:
        mask, sides, leaks = close_septal_leaks(mask, axes)
        rep["septal_leaks"] = leaks
        mask, more = _largest(mask)
        rep["septal_leaks"]["dropped_voxels"] = more["dropped_voxels"]
    # field-of-view cuts: flat faces of the bounding box with a large area of air in the last slice
    cuts = []
    open_faces = []
    for axis in range(3):
        for end, i in (("lo", lo[axis]), ("hi", hi[axis])):
            area = float(np.take(mask, i, axis=axis).sum()) * sp * sp
            if area >= CUT_MIN_MM2:
                world = ("left-right", "front-back", "up-down")[[ax["lr"], ax["ap"], ax["si"]].index(axis)]
                bottom = axis == ax["si"] and ((end == "lo") == (ax["si_sign"] > 0))
                cuts.append(
                    {
                        "axis": world,
                        "end": "bottom" if bottom else end,
                        "area_mm2": round(area, 1),
                        "kept_open": bool(bottom),
                    }
                )
                if bottom:
                    open_faces.append((axis, end))
    rep["field_of_view_cuts"] = cuts
    marks, lm_report = volume_landmarks(
        mask,
        vol,
        axes,
        side=side,
        sides=sides,
        choana_mm=rep["septal_leaks"]["choanae_behind_tip_mm"] if close_leaks else None,
    )
    rep["landmarks"] = lm_report
    v, f, surf_info = surface_of_mask(
        mask, vol.ijk_to_lps, open_faces=tuple(open_faces), face_budget=face_budget
    )
    rep["surface"] = surf_info
    rep["read_s"] = round(time.perf_counter() - t0, 2)
    src = dict(vol.source, units="mm", volume=rep, landmarks=marks, frame_of_file="patient LPS, mm")
    return SurfaceInput(v, f, src)


def _reader(path, **options):
    return read_volume(path, **options)


for _suffix in ("nii", "nii.gz", "nrrd"):
    register_reader(_suffix, _reader)
