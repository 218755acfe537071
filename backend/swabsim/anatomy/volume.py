"""Label volumes (NIfTI .nii/.nii.gz, NRRD .nrrd) as airway surfaces for the import pipeline.

``read_volume(path, label=1)`` reads the volume with its spacing, orientation and origin (NIfTI: the
sform/qform affine, RAS world; NRRD: ``space``, ``space directions`` and ``space origin``, LPS or
RAS), converts every voxel index to patient LPS millimetres, selects the label (``label="all"``: every
non-zero voxel), and then, on the voxel mask:

1. checks it: 3-D, an integer label image (a float image with non-integer values is refused), sane
   spacing (0.05-5 mm), at most ``MAX_VOXELS`` voxels, the label present and not empty;
2. drops specks (connected pieces under ``SPECK_VOXELS``) and keeps the largest piece;
3. closes septal leaks (:func:`swabsim.anatomy.volume_septum.close_septal_leaks`; with one label
   per passage, :func:`~swabsim.anatomy.volume_septum.wall_between_passages` instead): the nasal air is split into a right and a left
   part by a watershed of its distance transform; where the parts meet in front of the choanae the
   meeting surface is set to tissue, and each piece is reported (position behind the nose tip,
   voxels, area; at most ``LEAK_MAX_MM2``: a leak, larger: a contact, walled off too);
4. marks field-of-view cuts: a face of the label's bounding box where the label is cut flat (at least
   ``CUT_MIN_MM2`` of air in its last slice) at the bottom is left open, so that the importer keeps it
   as a free outlet (the open pharynx); other flat cuts are closed (tissue);
5. marching cubes (scikit-image) at the voxel size, Taubin smoothing (volume preserving, trimesh),
   decimation to the face budget (manifold3d ``simplify``), in LPS mm (``source['units'] = 'mm'``):
   :mod:`swabsim.anatomy.volume_surface`.

The landmarks for real anatomy come from the volume too (:mod:`swabsim.anatomy.volume_landmarks`),
computed on the nasal airway without the sinuses, and passed to the pipeline as overrides in the same
LPS mm coordinates (``source['landmarks']``).

One file of about 650 lines: reading, the header checks and the reader's own steps on one label mask,
in the order :func:`read_volume` runs them; the septum, the surface and the landmarks have their own
modules (``volume_septum``, ``volume_surface``, ``volume_landmarks``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
from scipy import ndimage

from .readers import ImportRefused, SurfaceInput
from .volume_landmarks import volume_landmarks
from .volume_septum import close_septal_leaks, label_parts, wall_between_passages
from .volume_surface import DEFAULT_FACE_BUDGET, surface_of_mask

__all__ = [
    "MAX_VOXELS",
    "LabelVolume",
    "SideRefused",
    "anatomical_axes",
    "check_labels_connect",
    "check_orientation",
    "isotropic",
    "label_text",
    "load_volume",
    "mask_of",
    "parse_label",
    "read_volume",
]

log = logging.getLogger(__name__)

MAX_VOXELS = 400_000_000
SPACING_RANGE_MM = (0.05, 5.0)
SPECK_VOXELS = 64
CUT_MIN_MM2 = 20.0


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
    try:
        img = nib.load(str(path))
        hdr_dtype = img.get_data_dtype()
        shape = img.shape
    except Exception as exc:
        raise ImportRefused(
            f"file: {path.name} is not a readable NIfTI image ({type(exc).__name__}: {exc})"[:300]
        ) from None
    _check_shape(path, shape)
    ras = np.asarray(img.affine, float)
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ras
    try:
        data = np.asarray(img.dataobj)
    except Exception as exc:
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
    try:
        hdr = nrrd.read_header(str(path))
    except Exception as exc:
        raise ImportRefused(
            f"file: {path.name} is not a readable NRRD image ({type(exc).__name__}: {exc})"[:300]
        ) from None
    _check_shape(path, tuple(int(s) for s in hdr.get("sizes", ())))
    try:
        data, hdr = nrrd.read(str(path))
    except Exception as exc:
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


def parse_label(label) -> str | tuple[int, ...]:
    """``label`` as "all" or a tuple of integers: an int, "3", "3,4,5" or a list [3, 4, 5]."""
    if isinstance(label, str) and label.strip().lower() == "all":
        return "all"
    items = label if isinstance(label, (list, tuple)) else str(label).split(",")
    out = []
    for x in items:
        try:
            v = int(str(x).strip())
        except (TypeError, ValueError):
            raise ImportRefused(
                f"label: {label!r} is not an integer, a comma list of integers (3,4,5) or 'all'"
            ) from None
        if v <= 0:
            raise ImportRefused(f"label: {v} is not a label (labels are integers > 0; 0 is background)")
        if v not in out:
            out.append(v)
    if not out:
        raise ImportRefused("label: empty; give N, a comma list such as 3,4,5, or 'all'")
    return tuple(out)


def label_text(label) -> str:
    lab = parse_label(label)
    return "all" if lab == "all" else ",".join(str(x) for x in lab)


def mask_of(vol: LabelVolume, label="1", name: str = "") -> np.ndarray:
    """Boolean mask of ``label``: an integer, a set of them ("3,4,5" or a list), or "all" (every
    non-zero voxel). Every label of a set must be present."""
    data = vol.data
    lab = parse_label(label)
    if lab == "all":
        mask = data != 0
        what = "any non-zero label"
    else:
        present_all = np.unique(data)
        present = [int(x) for x in present_all[present_all != 0]]
        missing = [x for x in lab if x not in present]
        if missing:
            raise ImportRefused(
                f"label: {name or 'the volume'} has no voxel of label {','.join(map(str, missing))}; "
                f"labels present: {present[:20] or 'none (all background)'}; pass --label with labels "
                "that are present (e.g. 3,4,5) or --label all"
            )
        mask = np.isin(data, lab)
        what = f"label {','.join(map(str, lab))}"
    if not mask.any():
        raise ImportRefused(f"label: the mask of {what} is empty (the volume is all background)")
    return mask


# ----------------------------------------------------------------------------------------------
# header faults and anisotropic voxels

PHARYNX_DROP_MIN_MM = 2.0  # the back of the airway must sit this much lower (or higher) to decide
HEIGHT_OVER_LENGTH_MIN = 0.5  # an adult airway's height over its front-to-back length (NasalSeg: >= 0.54)


def check_orientation(mask: np.ndarray, vol: LabelVolume, name: str = "") -> tuple[LabelVolume, dict]:
    """Check the header against the anatomy and correct what can be told from the data.

    - Up-down: the nasopharynx descends behind the nasal cavity, so the back quarter of the airway
      (front-to-back) sits lower than its front half (NasalSeg: 4.9-27.8 mm lower on 91 correct
      headers, the CBCT 20.6 mm). If it sits higher, the header's superior axis is reversed (the
      voxels are in the usual order): the axis is flipped and the origin moved so that the volume
      keeps its place.
    - Slice spacing: the airway's height over its front-to-back length is at least 0.54 in every
      NasalSeg case with a correct header (CBCT 1.22). Below ``HEIGHT_OVER_LENGTH_MIN`` the header's
      spacing along up-down cannot be right (e.g. 1.0 mm written for 1.5 mm slices): refused with the
      spacing that would make the airway plausible.
    Returns (the volume with a corrected geometry, report)."""
    ax = anatomical_axes(vol)
    idx = np.argwhere(mask)
    if len(idx) > 200_000:
        idx = idx[:: len(idx) // 200_000 + 1]
    w = vol.to_lps(idx)
    ap, up = w[:, 1], w[:, 2]  # LPS: +y posterior, +z superior
    lo, hi = np.quantile(ap, [0.01, 0.99])
    front = ap < lo + 0.5 * (hi - lo)
    back = ap > lo + 0.75 * (hi - lo)
    drop = float(up[back].mean() - up[front].mean()) if back.any() and front.any() else 0.0
    rep: dict = {"back_minus_front_height_mm": round(drop, 1)}
    if drop > PHARYNX_DROP_MIN_MM:
        si = ax["si"]
        m = vol.ijk_to_lps.copy()
        n = vol.data.shape[si] if vol.data is not None else mask.shape[si]
        col = m[:3, si].copy()
        m[:3, 3] = m[:3, 3] + col * (n - 1)
        m[:3, si] = -col
        src = dict(vol.source, ijk_to_lps_header=vol.ijk_to_lps.tolist(), ijk_to_lps=m.tolist())
        vol = LabelVolume(vol.data, m, src)
        rep["corrected"] = (
            f"the header's up-down axis is reversed (the back of the airway, the nasopharynx, sat "
            f"{drop:.1f} mm above its front): flipped it, keeping the volume in place"
        )
        log.info("%s: %s", name, rep["corrected"])
        w = vol.to_lps(idx)
        up = w[:, 2]
    height = float(np.subtract(*np.quantile(up, [0.99, 0.01])))
    length = float(hi - lo)
    ratio = height / max(length, 1e-9)
    rep["height_mm"], rep["length_mm"] = round(height, 1), round(length, 1)
    rep["height_over_length"] = round(ratio, 3)
    if ratio < HEIGHT_OVER_LENGTH_MIN:
        s_si = float(vol.spacing[ax["si"]])
        need = s_si * 0.65 / ratio
        raise ImportRefused(
            f"file: {name or 'the volume'}: spacing {s_si:g} mm along up-down makes the airway {height:.0f} mm "
            f"tall over {length:.0f} mm front to back (height/length {ratio:.2f}, an adult airway has "
            f"at least {HEIGHT_OVER_LENGTH_MIN:g}): the header's slice spacing is probably wrong (about "
            f"{need:.1f} mm would be typical); fix 'space directions' (NRRD) or pixdim (NIfTI) and retry"
        )
    return vol, rep


def isotropic(mask: np.ndarray, vol: LabelVolume, extra=()) -> tuple[np.ndarray, LabelVolume, dict]:
    """Resample an anisotropic mask to cubic voxels of the smallest spacing (linear interpolation of
    the mask, threshold 0.5), so that every later step works in isotropic index space. ``extra``:
    more masks resampled on the same grid (cropped to the mask's bounding box, 2 voxels padded);
    returned in ``report["extra"]``."""
    sp = vol.spacing
    if sp.max() / sp.min() < 1.01:
        return mask, vol, ({"extra": list(extra)} if extra else {})
    t0 = time.perf_counter()
    iso = float(sp.min())
    box = ndimage.find_objects(mask.astype(np.uint8))[0]
    pad = [(max(s_.start - 2, 0), min(s_.stop + 2, n)) for s_, n in zip(box, mask.shape)]
    factor = sp / iso

    def resample(x):
        out = x[tuple(slice(a, b) for a, b in pad)].astype(np.float32)
        for axis, f in enumerate(factor):
            if abs(f - 1.0) < 1e-6:
                continue
            n = out.shape[axis]
            pos = np.arange(int(np.floor((n - 1) * f)) + 1) / f  # separable trilinear interpolation
            i0 = np.minimum(np.floor(pos).astype(np.int64), n - 2)
            shape = [1, 1, 1]
            shape[axis] = len(pos)
            wt = (pos - i0).astype(np.float32).reshape(shape)
            out = np.take(out, i0, axis=axis) * (1 - wt) + np.take(out, i0 + 1, axis=axis) * wt
        return out >= 0.5

    out = resample(mask)
    m = vol.ijk_to_lps.copy()
    m[:3, 3] = vol.to_lps([a for a, _ in pad])
    m[:3, :3] = m[:3, :3] / factor  # each axis's step, now iso mm long
    new = LabelVolume(None, m, dict(vol.source))
    rep = {
        "resampled_to_mm": iso,
        "from_spacing_mm": [round(float(s), 4) for s in sp],
        "shape": list(out.shape),
        "resample_s": round(time.perf_counter() - t0, 2),
    }
    if extra:  # a sub-mask stays a sub-mask (interpolation is monotone); others are cropped to the box
        rep["extra"] = [resample(x) for x in extra]
    return out, new, rep


# ----------------------------------------------------------------------------------------------
# pieces and axes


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


# ----------------------------------------------------------------------------------------------
# the reader


PHARYNX_KEPT_MIN = 0.05  # the share of the pharynx label that must be part of the airway


class SideRefused(ImportRefused):
    """The modelled side's nasal cavity does not reach the nasopharynx; ``other`` names the side
    that does (``swabsim population import`` then imports that side, with a note)."""

    def __init__(self, message: str, other: str):
        super().__init__(message)
        self.other = other


def _gap_mm(data: np.ndarray, spacing, a: int, b: int) -> float:
    """The least distance (mm, voxel centres) from a voxel of label ``a`` to one of label ``b``."""
    sel_b = data == b
    box = ndimage.find_objects((sel_b | (data == a)).astype(np.uint8))[0]
    dist = ndimage.distance_transform_edt(data[box] != a, sampling=spacing)
    return float(dist[sel_b[box]].min())


def check_labels_connect(vol: LabelVolume, parts: dict, kept: np.ndarray, side: str, name: str) -> dict:
    """Refuse, with the gap in mm, a selection whose largest connected piece (``kept``) leaves no
    path from the modelled side's nostril to the nasopharynx label: the pharynx not in it at all
    (:class:`ImportRefused`: no side can be imported), or the modelled side's cavity not in it
    (:class:`SideRefused`, naming the other side when that one is in it). Returns a report of the
    cavities left out (the other side's: its nostril is not used)."""
    data, sp = vol.data, vol.spacing
    ph = parts.get("pharynx")
    rep: dict = {}
    if ph is None:
        return rep

    def inside(v, share=0.5):
        n = int((data == v).sum())
        return int((kept & (data == v)).sum()) >= share * max(n, 1)

    # the pharynx in the piece at all (P080: 13 % of its label, the rest an island behind it)
    if not inside(ph, PHARYNX_KEPT_MIN):
        gaps = {w: _gap_mm(data, sp, parts[w], ph) for w in ("right", "left")}
        raise ImportRefused(
            f"label: {name}: the nasopharynx (label {ph}) touches neither nasal cavity (label "
            f"{parts['right']} {gaps['right']:.1f} mm, label {parts['left']} {gaps['left']:.1f} mm away, "
            "voxel centres): no path from a nostril to the target, on either side, and --landmarks "
            "cannot add one; join the labels at the choanae and retry"
        )
    other = "left" if side == "right" else "right"
    for which in ("right", "left"):
        if inside(parts[which]):
            continue
        gap = _gap_mm(data, sp, parts[which], ph)
        msg = (
            f"the {which} nasal cavity (label {parts[which]}) does not connect to the nasopharynx "
            f"(label {ph}; {gap:.1f} mm apart at the nearest, voxel centres)"
        )
        if which == side:
            if inside(parts[other]):
                raise SideRefused(
                    f"label: {name}: {msg}: no path from its nostril to the target; import the "
                    f"{other} side (--side {other}; swabsim population import does so by itself) "
                    "or join the labels",
                    other,
                )
            raise ImportRefused(f"label: {name}: {msg}, nor does the {other} one; join the labels")
        rep.setdefault("notes", []).append(msg + "; its nostril is not used")
    return rep


def _passages_from_labels(mask, extra, parts, axes, side, name, notes=()):
    """The septum and the sides from the passage labels: wall where they touch, keep the largest
    piece, refuse if the modelled passage no longer reaches the rest; choanae from the pharynx label."""
    right, left = extra[0] & mask, extra[1] & mask
    sp = axes["sp"]
    wall, rep = wall_between_passages(right, left, sp)
    mask = mask & ~wall
    right &= ~wall
    n_r, n_l = int(right.sum()), int(left.sum())
    # both passages, for the septum's plane (with a cavity that is not part of the airway)
    septum_mask = (mask | extra[0] | extra[1]) & ~wall
    mask, more = _largest(mask)
    rep["dropped_voxels"] = more["dropped_voxels"]
    right &= mask
    left &= mask
    rep["passages_from_labels"] = {k: (int(v) if v is not None else None) for k, v in parts.items()}
    if notes:  # cavities left out of the largest piece (check_labels_connect)
        rep["notes"] = list(notes)
    for which, before, after in (("right", n_r, int(right.sum())), ("left", n_l, int(left.sum()))):
        if before and after < 0.5 * before:  # cut off by the wall between the passages
            msg = (
                f"the {which} nasal cavity (label {parts[which]}) does not connect to the rest of the "
                "airway (the largest connected piece"
                + (f", with the nasopharynx label {parts['pharynx']})" if parts["pharynx"] else ")")
            )
            if which == side:
                other = "left" if side == "right" else "right"
                raise SideRefused(
                    f"label: {name}: {msg}: no path from its nostril to the nasopharynx; import the "
                    f"other side (--side {other}; swabsim population import does so by itself) or fix "
                    "the labels",
                    other,
                )
            rep.setdefault("notes", []).append(msg + "; its nostril is not used")
    sides = np.zeros(mask.shape, np.int8)
    sides[right] = -1
    sides[left] = 1
    ch = None
    if len(extra) > 2:
        ph = np.argwhere(extra[2] & mask)
        if len(ph):
            d = (ph[:, axes["ap"]] - axes["tip"]) * axes["ap_sign"] * sp
            ch = float(np.quantile(d, 0.02))
    rep["choanae_behind_tip_mm"] = ch
    rep["choanae_method"] = "the front of the pharynx label (2 % quantile of its depth behind the tip)"
    rep["closed"], rep["contacts"] = [], []
    # the septum's plane from both passages only where the other passage was dropped (else, as
    # everywhere, from the kept airway)
    return mask, sides, rep, (septum_mask if rep.get("notes") else None)


def read_volume(
    path,
    label="1",
    face_budget: int = DEFAULT_FACE_BUDGET,
    close_leaks: bool = True,
    side: str = "right",
    given_landmarks=(),
    **_options,
) -> SurfaceInput:
    """Reader for the import pipeline: the label's surface in LPS mm, with the volume's landmarks.

    ``given_landmarks``: the names of the landmarks the user passes (--landmarks); if any is given and
    the volume's landmarks cannot be placed, the surface is returned without them (reported in
    ``source.volume.landmarks.failed``) and the pipeline uses the given ones and its surface estimates."""
    path = Path(path)
    t0 = time.perf_counter()
    vol = load_volume(path)
    full = mask_of(vol, label, path.name)
    mask, piece_info = _largest(full)
    vol, header = check_orientation(mask, vol, path.name)
    # the parts from every voxel of the selection (a cavity left out of the largest piece included)
    parts = label_parts(vol.data, parse_label(label), full, vol) if close_leaks else None
    extra = []
    if parts:
        piece_info["left_out"] = check_labels_connect(vol, parts, mask, side, path.name)
        # the passages whole (a dropped cavity still shapes the septum); the pharynx in the piece
        extra = [full & (vol.data == parts["right"]), full & (vol.data == parts["left"])]
        if parts["pharynx"] is not None:
            extra.append(mask & (vol.data == parts["pharynx"]))
    del full
    mask, vol, resampled = isotropic(mask, vol, extra=extra)
    extra = resampled.pop("extra", [])
    if resampled:
        mask, more = _largest(mask)
        piece_info["dropped_voxels_after_resampling"] = more["dropped_voxels"]
    sp = float(vol.spacing.min())
    rep: dict = {"label": label_text(label), "voxels": int(mask.sum()), **piece_info, "header": header}
    if resampled:
        rep["resampled"] = resampled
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
    septum_mask = None
    if parts:
        mask, sides, leaks, septum_mask = _passages_from_labels(
            mask, extra, parts, axes, side, path.name, piece_info["left_out"].get("notes", ())
        )
        rep["septal_leaks"] = leaks
    elif close_leaks:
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
    try:
        marks, lm_report = volume_landmarks(
            mask,
            vol,
            axes,
            side=side,
            sides=sides,
            septum_mask=septum_mask,
            choana_mm=rep["septal_leaks"]["choanae_behind_tip_mm"] if close_leaks else None,
        )
    except ImportRefused as exc:
        if not given_landmarks:
            raise
        # the user gave landmarks (--landmarks): they and the surface's estimates are used instead
        marks, lm_report = {}, {"failed": str(exc), "given": list(given_landmarks)}
        log.info("%s: the volume's landmarks failed (%s); using the given ones", path.name, exc)
    rep["landmarks"] = lm_report
    v, f, surf_info = surface_of_mask(
        mask, vol.ijk_to_lps, open_faces=tuple(open_faces), face_budget=face_budget
    )
    rep["surface"] = surf_info
    rep["read_s"] = round(time.perf_counter() - t0, 2)
    src = dict(vol.source, units="mm", volume=rep, landmarks=marks, frame_of_file="patient LPS, mm")
    return SurfaceInput(v, f, src)
