"""Mucosa maps: thickness h (m) and modulus E_m (Pa) of the soft layer over the wall, per point of the
tissue surface, from the anatomy's landmarks, capped by the tissue actually there.

What the maps are for: the ``mucosa`` tissue law (:mod:`swabsim.physics.contact`, issue 18) models the
wall as a viscoelastic layer of thickness h and modulus E_m over a stiff support. The engine reads h and
E_m at each contact point from the grid field's node table (columns 4 and 5, trilinear like the
distance; :meth:`swabsim.anatomy.sdf.GridField.query_tissue`).

**Regions** (:func:`classify`). Each surface point q (with its outward normal n, tissue -> air) is
placed in the clinical frame of the anatomy (+x posterior from the nostril centre, +z superior) by its
landmarks: depth x, height above the palate plane z_f, signed distance to the septum plane s (normal
toward the modelled side). The first rule that applies names the region:

1. ``outer``: more than ``OUTER_DISTANCE`` from the airway surface (the outer skin of the derived tissue
   block, the nostril prisms): no swab that stays in the nose gets there. Only with a ``focus``.
2. ``floor``: facing up (n . z >= ``FACING``), within ``FLOOR_BAND`` above the palate plane, from the
   valve back to the choana (``valve_x <= x <= choana_x``).
3. ``septum``: x <= choana_x, facing sideways (|n . s_n| >= ``FACING``), and the wall's medial point
   (q - t* n, where the inward ray meets the tissue's medial axis, see the cap below) within
   ``SEPTUM_BAND`` of the septum plane. Using the wall's middle rather than the surface keeps both
   faces of a deviated septum in the region, and keeps out the turbinates' medial faces (their tissue
   lies lateral of them).
4. ``valve``: |x - valve_x| <= ``VALVE_HALF`` (the lateral wall at the internal nasal valve: upper
   lateral cartilage, head of the inferior turbinate).
5. ``vestibule``: x < valve_x - ``VALVE_HALF`` (skin of the vestibule).
6. ``turbinates``: valve_x + ``VALVE_HALF`` < x <= choana_x (turbinates, meatuses, lateral wall, roof).
7. ``nasopharynx``: x > choana_x.

valve_x and choana_x (:func:`landmark_depths`): an override in ``metadata['mucosa']`` (``valve_x_m``,
``choana_x_m``), else the phantom's generator values (``metadata['dimensions']``), else for the choana
a label volume's landmarks (the choanae's depth behind the nose tip relative to the target's), else
estimated from the grid: the valve is the depth 5-35 mm in with the least air on the modelled side of
the septum, within 25 mm of the floor; the choana the front of the run of coronal slices, ending at
the target, in which some height 2-20 mm above the floor is air all across the septum band (no
septum left, however deviated).

**Values** (:data:`REGIONS`): thickness h and modulus E_m per region. Thickness from Saunders et al.
1995 (septum and valve thicker, about 3.5 mm on average and up to 5 mm; nasal floor under 0.5 mm;
turbinates 1-3 mm); elsewhere (vestibule, nasopharynx, outer) 1 mm, the mucosa law's default
(``MUCOSA_THICKNESS``); a built phantom's ``turbinate_swelling`` (mucosal thickening, 0-3 mm) adds to
the turbinates' 2 mm. Modulus 250 kPa everywhere: nasal mucosa has no published modulus; oral mucosa
has a shear modulus of about 83 kPa (Wakabayashi and Suzuki 2013), so E = 3G = 250 kPa for an
incompressible solid. ``metadata['mucosa']['regions']`` overrides any region's ``thickness_m`` and
``modulus_pa``. Region values are blended along the surface with a normalised Gaussian of
``BLEND_SIGMA`` (so a swab sliding from the floor onto the septum sees no jump in stiffness).

**The cap** (:func:`tissue_depth`). The layer must never be thicker than the tissue at that point:
a swab that compresses the layer (and then the support) along -n must not reach the wall's mid-plane,
where the distance field turns to the other side and would push the swab through. For every surface
node the depth t* at which the signed distance stops decreasing along -n (the tissue's medial axis:
half the thickness of a slab) is found by marching the same trilinear field the engine queries, in
steps of half a voxel, to at most ``max h / CAP_FRACTION`` (beyond which the cap cannot bind), with a
parabola through the three samples around the minimum. Then h <= ``CAP_FRACTION`` x t*: with
``CAP_FRACTION`` = 0.5 the compressed layer leaves half of the tissue's half-thickness to the support.
``MIN_THICKNESS`` keeps h > 0 on walls thinner than the grid resolves.

**Grid.** All this is computed on the shell nodes (within one voxel of the tissue surface), and every
other node takes the values of its nearest shell node (the Euclidean distance transform), as the
distance field's closest points do. The result is cached by the grid's content and the rule's inputs
(:func:`swabsim.cache.cached_arrays`, namespace ``mucosa``): an anatomy stored before the maps
existed gets its map computed on its first load, deterministically, and never stored in its folder.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..cache import cache_key, cached_arrays

__all__ = [
    "BLEND_SIGMA",
    "CAP_FRACTION",
    "MIN_THICKNESS",
    "MUCOSA_VERSION",
    "REGIONS",
    "REGION_NAMES",
    "attach",
    "classify",
    "compute_map",
    "landmark_depths",
    "region_values",
    "summary",
    "tissue_depth",
    "uniform_summary",
]

log = logging.getLogger(__name__)

MM = 1e-3
MUCOSA_VERSION = 1  # bump when the rule changes (part of the cache key)

#: region -> (thickness m, modulus Pa, source)
REGIONS: dict[str, tuple[float, float, str]] = {
    "septum": (3.5 * MM, 250e3, "Saunders et al. 1995: septum about 3.5 mm on average, up to 5 mm"),
    "valve": (3.5 * MM, 250e3, "Saunders et al. 1995: nasal valve region thick, like the septum"),
    "floor": (0.4 * MM, 250e3, "Saunders et al. 1995: nasal floor under 0.5 mm"),
    "turbinates": (2.0 * MM, 250e3, "Saunders et al. 1995: turbinates 1-3 mm (middle of the range)"),
    "vestibule": (1.0 * MM, 250e3, "default: the mucosa law's 1 mm"),
    "nasopharynx": (1.0 * MM, 250e3, "default: the mucosa law's 1 mm"),
    "outer": (
        1.0 * MM,
        250e3,
        "default: the outer skin of the tissue block (no swab in the nose reaches it)",
    ),
}
REGION_NAMES = tuple(REGIONS)  # region code = index
MODULUS_SOURCE = (
    "nasal mucosa has no published modulus; oral mucosa shear modulus about 83 kPa "
    "(Wakabayashi and Suzuki 2013), E = 3 G = 250 kPa"
)

CAP_FRACTION = 0.5  #: h <= CAP_FRACTION x the tissue depth to the medial axis along -n
MIN_THICKNESS = 0.05 * MM  #: h never below this (walls thinner than the grid resolves)
BLEND_SIGMA = 0.5 * MM  #: Gaussian blend of the region values along the surface
FACING = 0.5  #: cos 60 deg: "facing up / sideways"
FLOOR_BAND = 3.0 * MM  #: floor: within this height above the palate plane
SEPTUM_BAND = 4.0 * MM  #: septum: the wall's medial point within this of the septum plane
VALVE_HALF = 5.0 * MM  #: valve region: within this of valve_x along x
OUTER_DISTANCE = 2.0 * MM  #: outer: surface points farther than this from any airway vertex
DEFAULT_VALVE_X = 15.0 * MM  # only if the grid estimate fails
DEFAULT_CHOANA_BEHIND_TARGET = 20.0 * MM  # only if the grid estimate fails: choana_x = target x - this


# ----------------------------------------------------------------------------------------------
# tissue depth along the inward normal


@numba.njit(cache=True, inline="always")
def _trilinear_distance(px, py, pz, table, origin_scaled, inv_h, qmax, ny, nz, spacing):
    q0 = px * inv_h - origin_scaled[0]
    q1 = py * inv_h - origin_scaled[1]
    q2 = pz * inv_h - origin_scaled[2]
    c0 = min(max(q0, 0.0), qmax[0])
    c1 = min(max(q1, 0.0), qmax[1])
    c2 = min(max(q2, 0.0), qmax[2])
    i0, i1, i2 = np.floor(c0), np.floor(c1), np.floor(c2)
    f0, f1, f2 = c0 - i0, c1 - i1, c2 - i2
    base = int(i0) * ny * nz + int(i1) * nz + int(i2)
    acc = 0.0
    for di in range(2):
        w0 = f0 if di else 1.0 - f0
        for dj in range(2):
            w1 = f1 if dj else 1.0 - f1
            for dk in range(2):
                w = w0 * w1 * (f2 if dk else 1.0 - f2)
                acc += w * table[base + di * ny * nz + dj * nz + dk, 0]
    o0, o1, o2 = q0 - c0, q1 - c1, q2 - c2
    return acc + spacing * np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


@numba.njit(cache=True)
def _march(starts, dirs, table, origin_scaled, inv_h, qmax, ny, nz, spacing, step, smax, out):
    """For each start (on the surface) and unit direction (into the tissue): the depth along the ray at
    which the trilinear distance stops decreasing (parabolic vertex of the first local minimum), or
    smax if it keeps decreasing."""
    n_steps = int(np.ceil(smax / step))
    for i in range(starts.shape[0]):
        px, py, pz = starts[i, 0], starts[i, 1], starts[i, 2]
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        d_prev2 = 0.0
        d_prev = _trilinear_distance(px, py, pz, table, origin_scaled, inv_h, qmax, ny, nz, spacing)
        found = smax
        for k in range(1, n_steps + 1):
            s = k * step
            d = _trilinear_distance(
                px + s * dx, py + s * dy, pz + s * dz, table, origin_scaled, inv_h, qmax, ny, nz, spacing
            )
            if d >= d_prev:  # stopped decreasing: the minimum is at (k - 1) steps, refine
                t = (k - 1) * step
                if k >= 2:
                    den = d_prev2 - 2.0 * d_prev + d
                    if den > 0.0:
                        off = 0.5 * (d_prev2 - d) / den  # in steps, within [-0.5, 0.5]
                        t += min(max(off, -0.5), 0.5) * step
                found = min(max(t, 0.0), smax)
                break
            d_prev2 = d_prev
            d_prev = d
        out[i] = found


def tissue_depth(field, points: np.ndarray, normals: np.ndarray, max_depth: float) -> np.ndarray:
    """Depth (m) from each surface point along -normal to where the field's signed distance stops
    decreasing (the tissue's medial axis; half the thickness of a slab), at most ``max_depth``.

    Measured on the same trilinear field the engine queries (``field``: a GridField), so it is the
    depth at which that field's nearest wall turns to the other side; steps of half a voxel and a
    parabola through the three samples around the minimum."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = np.ascontiguousarray(-n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30))
    out = np.empty(len(p))
    _, ny, nz = field.shape
    _march(
        p,
        n,
        np.ascontiguousarray(field._table[:, :1]),
        field._origin_scaled,
        field._inv_h,
        field._qmax,
        ny,
        nz,
        field.spacing,
        0.5 * field.spacing,
        float(max_depth),
        out,
    )
    return out


# ----------------------------------------------------------------------------------------------
# landmarks and regions


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _frame(meta: dict) -> dict:
    """The landmark planes the rule uses, as arrays."""
    pal = meta["palate_plane"]
    sep = meta["septum_plane"]
    return {
        "pal_p": np.asarray(pal["point"], float),
        "pal_n": _unit(pal["normal"]),
        "sep_p": np.asarray(sep["point"], float),
        "sep_n": _unit(sep["normal"]),
        "target_x": float(meta["target"]["center"][0]),
    }


def landmark_depths(field, meta: dict) -> dict:
    """valve_x and choana_x (m along the clinical +x) and where each came from (``generator``,
    ``override``, ``grid``, ``default``); see the module docstring."""
    over = meta.get("mucosa", {}) or {}
    dims = meta.get("dimensions", {}) or {}
    out: dict = {}
    for key, dim in (("valve_x_m", "valve_x_m"), ("choana_x_m", "choana_x_m")):
        if key in over:
            out[key], out[key.replace("_m", "_source")] = float(over[key]), "override"
        elif dim in dims:
            out[key], out[key.replace("_m", "_source")] = float(dims[dim]), "generator"
    fr = _frame(meta)
    vol = ((meta.get("source") or {}).get("volume") or {}).get("landmarks") or {}
    if "choana_x_m" not in out and "choanae_behind_tip_mm" in vol and "target_behind_tip_mm" in vol:
        # a label volume's landmarks: the choanae's depth behind the nose tip, relative to the target's
        gap = (float(vol["target_behind_tip_mm"]) - float(vol["choanae_behind_tip_mm"])) * MM
        out["choana_x_m"], out["choana_x_source"] = fr["target_x"] - gap, "volume"
    if "valve_x_m" in out and "choana_x_m" in out:
        return out
    est = _estimate_depths(field, fr, out.get("valve_x_m"))
    for key in ("valve_x_m", "choana_x_m"):
        if key not in out:
            out[key] = est[key]
            out[key.replace("_m", "_source")] = est[key.replace("_m", "_source")]
    return out


def _estimate_depths(field, fr: dict, valve_x: float | None) -> dict:
    """The valve and the choana from the grid: air node counts per coronal slice (step one voxel)."""
    h = field.spacing
    lo, hi = field.bounds
    ys = np.arange(lo[1], hi[1], h)
    zs = np.arange(lo[2], hi[2], h)
    yy, zz = np.meshgrid(ys, zs, indexing="ij")

    def slice_points(x):
        return np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], axis=1)

    def rel(pts):
        s = (pts - fr["sep_p"]) @ fr["sep_n"]
        zf = (pts - fr["pal_p"]) @ fr["pal_n"]
        return s, zf

    out = {}
    if valve_x is None:
        xs = np.arange(5 * MM, 35 * MM, h)
        counts = []
        for x in xs:
            pts = slice_points(x)
            s, zf = rel(pts)
            keep = (s > 0) & (s < 25 * MM) & (zf > -5 * MM) & (zf < 25 * MM)
            d, _ = field.query(pts[keep])
            counts.append(int((d > 0).sum()))
        counts = np.asarray(counts)
        if counts.max() > 0:
            valve_x = float(xs[int(np.argmin(np.where(counts > 0, counts, counts.max() + 1)))])
            out["valve_x_m"], out["valve_x_source"] = valve_x, "grid"
        else:
            valve_x = DEFAULT_VALVE_X
            out["valve_x_m"], out["valve_x_source"] = valve_x, "default"
    # the choana: the front of the run of slices, ending at the target, where the septum is gone: some
    # height 2-20 mm above the floor is air all across the septum band (|s| <= SEPTUM_BAND), so a
    # deviated septum, whose tissue leaves the fitted plane, still counts as septum
    choana = None
    need = int(0.8 * 2 * SEPTUM_BAND / h)
    for x in np.arange(fr["target_x"] - 3 * MM, valve_x + 10 * MM, -h):
        pts = slice_points(x)
        s, zf = rel(pts)
        keep = (np.abs(s) <= SEPTUM_BAND) & (zf > 2 * MM) & (zf < 20 * MM)
        d = np.full(len(pts), np.nan)
        d[keep], _ = field.query(pts[keep])
        d = d.reshape(yy.shape)  # (y, z)
        kept = np.isfinite(d)
        open_rows = (kept.sum(axis=0) >= need) & np.all(np.where(kept, d > 0.2 * MM, True), axis=0)
        if not open_rows.any():  # tissue across every height: the septum is here
            break
        choana = float(x)
    if choana is None:
        out["choana_x_m"] = fr["target_x"] - DEFAULT_CHOANA_BEHIND_TARGET
        out["choana_x_source"] = "default"
    else:
        out["choana_x_m"], out["choana_x_source"] = choana, "grid"
    return out


def classify(
    points: np.ndarray,
    normals: np.ndarray,
    meta: dict,
    depths: dict,
    medial_depth: np.ndarray | None = None,
    near_airway: np.ndarray | None = None,
) -> np.ndarray:
    """Region codes (indices into :data:`REGION_NAMES`) of surface points (P, 3) with outward normals
    (P, 3), by the rule of the module docstring. ``medial_depth`` (P,): t* of each point (default 0:
    the surface itself decides); ``near_airway`` (P,) bool: False marks ``outer`` (default all True)."""
    q = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    fr = _frame(meta)
    vx, cx = depths["valve_x_m"], depths["choana_x_m"]
    x = q[:, 0]
    zf = (q - fr["pal_p"]) @ fr["pal_n"]
    t = np.zeros(len(q)) if medial_depth is None else np.asarray(medial_depth, float)
    s_mid = (q - t[:, None] * n - fr["sep_p"]) @ fr["sep_n"]
    up = n @ fr["pal_n"]
    side = np.abs(n @ fr["sep_n"])
    code = np.full(len(q), REGION_NAMES.index("nasopharynx"), dtype=np.uint8)
    rules = [
        ("turbinates", x <= cx),
        ("vestibule", x < vx - VALVE_HALF),
        ("valve", np.abs(x - vx) <= VALVE_HALF),
        ("septum", (x <= cx) & (side >= FACING) & (np.abs(s_mid) <= SEPTUM_BAND)),
        ("floor", (up >= FACING) & (zf <= FLOOR_BAND) & (x >= vx) & (x <= cx)),
    ]
    if near_airway is not None:
        rules.append(("outer", ~np.asarray(near_airway, bool)))
    for name, mask in rules:  # later rules win: this list is the docstring's order, reversed
        code[mask] = REGION_NAMES.index(name)
    return code


def region_values(meta: dict) -> tuple[np.ndarray, np.ndarray]:
    """(thickness (R,) m, modulus (R,) Pa) per region code: :data:`REGIONS`; a built phantom's
    ``turbinate_swelling`` (``metadata['params']``, times its ``scale``) added to the turbinates'
    thickness; then ``metadata['mucosa']['regions']`` overrides ({region: {thickness_m, modulus_pa}}).
    Raises ValueError naming a bad override."""
    th = np.array([REGIONS[r][0] for r in REGION_NAMES])
    mo = np.array([REGIONS[r][1] for r in REGION_NAMES])
    # a built phantom's swollen turbinates: the swelling is mucosa (the generator grows them by it)
    swelling = float(((meta.get("params") or {}).get("turbinate_swelling")) or 0.0)
    th[REGION_NAMES.index("turbinates")] += max(swelling, 0.0) * float(
        (meta.get("params") or {}).get("scale", 1.0)
    )
    over = ((meta.get("mucosa") or {}).get("regions")) or {}
    for name, vals in over.items():
        if name not in REGIONS:
            raise ValueError(f"mucosa.regions: unknown region {name!r} (regions: {', '.join(REGION_NAMES)})")
        i = REGION_NAMES.index(name)
        for key, arr, lo, hi in (("thickness_m", th, 1e-5, 0.02), ("modulus_pa", mo, 1e3, 1e9)):
            if key in vals:
                v = float(vals[key])
                if not (np.isfinite(v) and lo <= v <= hi):
                    raise ValueError(f"mucosa.regions.{name}.{key}: must be in [{lo:g}, {hi:g}]")
                arr[i] = v
    return th, mo


# ----------------------------------------------------------------------------------------------
# the map on the grid


def _rule_inputs(meta: dict) -> dict:
    keys = ("palate_plane", "septum_plane", "target", "nostril")
    out = {k: meta.get(k) for k in keys}
    dims = meta.get("dimensions") or {}
    out["dimensions"] = {k: dims[k] for k in ("valve_x_m", "choana_x_m") if k in dims}
    out["mucosa"] = meta.get("mucosa") or {}
    params = meta.get("params") or {}
    out["params"] = {k: params[k] for k in ("turbinate_swelling", "scale") if k in params}
    vol = ((meta.get("source") or {}).get("volume") or {}).get("landmarks") or {}
    out["volume"] = {k: vol[k] for k in ("choanae_behind_tip_mm", "target_behind_tip_mm") if k in vol}
    return out


def compute_map(field, meta: dict, focus: np.ndarray | None = None) -> dict:
    """The mucosa map of a GridField for an anatomy's metadata: arrays ``thickness`` (grid shape,
    float32, m), ``modulus`` (grid shape float32, or ``modulus_uniform`` (1,) when it is uniform) and,
    per shell node (within one voxel of the surface), ``shell_ids``, ``shell_region``,
    ``shell_nominal`` (blended region thickness), ``shell_depth`` (t*), ``shell_thickness`` (after the
    cap); ``depths`` (valve_x, choana_x) and ``depth_sources``. Deterministic."""
    t0 = time.perf_counter()
    th_reg, mo_reg = region_values(meta)
    depths = landmark_depths(field, meta)
    shape = field.shape
    h = field.spacing
    table = field._table
    d_all = table[:, 0]
    shell_ids = np.flatnonzero(np.abs(d_all) <= h)
    d = d_all[shell_ids].astype(np.float64)
    nrm = table[shell_ids, 1:4].astype(np.float64)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    k = shell_ids % shape[2]
    j = (shell_ids // shape[2]) % shape[1]
    i = shell_ids // (shape[1] * shape[2])
    p = field.origin + h * np.stack([i, j, k], axis=1).astype(np.float64)
    q = p - d[:, None] * nrm  # the node's closest surface point
    max_depth = float(th_reg.max()) / CAP_FRACTION + h
    depth = tissue_depth(field, q, nrm, max_depth)
    near = None
    if focus is not None and len(focus):
        dist, _ = cKDTree(np.asarray(focus, float)).query(q, distance_upper_bound=OUTER_DISTANCE)
        near = np.isfinite(dist)
    region = classify(q, nrm, meta, depths, medial_depth=depth, near_airway=near)
    # blend the region values along the surface (normalised Gaussian over the shell nodes)
    sigma = BLEND_SIGMA / h
    weight = np.zeros(shape, dtype=np.float32)
    weight.ravel()[shell_ids] = 1.0
    wsum = ndimage.gaussian_filter(weight, sigma, mode="nearest", truncate=3.0).ravel()[shell_ids]

    def blend(values_per_region):
        g = np.zeros(shape, dtype=np.float32)
        g.ravel()[shell_ids] = values_per_region[region]
        return ndimage.gaussian_filter(g, sigma, mode="nearest", truncate=3.0).ravel()[shell_ids] / wsum

    nominal = blend(th_reg).astype(np.float64)
    capped = np.maximum(np.minimum(nominal, CAP_FRACTION * depth), MIN_THICKNESS)
    uniform_modulus = bool(np.all(mo_reg == mo_reg[0]))
    shell_mod = np.full(len(shell_ids), mo_reg[0]) if uniform_modulus else blend(mo_reg).astype(np.float64)
    # every other node: the values of its nearest shell node
    shell = np.zeros(shape, dtype=bool)
    shell.ravel()[shell_ids] = True
    ind = ndimage.distance_transform_edt(~shell, return_distances=False, return_indices=True)
    nearest = (ind[0].astype(np.int64) * shape[1] + ind[1]) * shape[2] + ind[2]
    del ind
    slot = np.full(int(np.prod(shape)), -1, dtype=np.int64)
    slot[shell_ids] = np.arange(len(shell_ids))
    src = slot[nearest.ravel()]
    del nearest
    thickness = capped.astype(np.float32)[src].reshape(shape)
    out = {
        "thickness": thickness,
        "shell_ids": shell_ids.astype(np.int64),
        "shell_region": region,
        "shell_nominal": nominal.astype(np.float32),
        "shell_depth": depth.astype(np.float32),
        "shell_thickness": capped.astype(np.float32),
        "depths": np.array([depths["valve_x_m"], depths["choana_x_m"]]),
        "depth_sources": np.array([depths["valve_x_source"], depths["choana_x_source"]]),
        "region_thickness": th_reg,
        "region_modulus": mo_reg,
    }
    if uniform_modulus:
        out["modulus_uniform"] = np.array([mo_reg[0]])
    else:
        out["modulus"] = shell_mod.astype(np.float32)[src].reshape(shape)
    log.info("mucosa map %s in %.1f s (%d shell nodes)", shape, time.perf_counter() - t0, len(shell_ids))
    return out


def summary(arrays: dict) -> dict:
    """Per region: node count, thickness min / p10 / median / p90 / max (mm, after the cap), the nominal
    region value, the median tissue depth t*, how often the cap binds (``cap_binds_fraction``: h below
    the blended region value) and how often it at least halves the value (``cap_halves_fraction``);
    overall over the wall (every region but ``outer``, the skin of the tissue block): the same, and
    ``below_resolution_fraction`` (walls so thin that MIN_THICKNESS, not the cap, sets h)."""
    region = arrays["shell_region"]
    th = arrays["shell_thickness"].astype(np.float64)
    nom = arrays["shell_nominal"].astype(np.float64)
    dep = arrays["shell_depth"].astype(np.float64)
    binds = th < nom * (1 - 1e-6)
    th_reg = arrays["region_thickness"]
    mo_reg = arrays["region_modulus"]
    regions = {}
    for code, name in enumerate(REGION_NAMES):
        m = region == code
        if not m.any():
            continue
        regions[name] = {
            "nodes": int(m.sum()),
            "thickness_min_mm": round(float(th[m].min()) / MM, 4),
            "thickness_p10_mm": round(float(np.quantile(th[m], 0.1)) / MM, 4),
            "thickness_median_mm": round(float(np.median(th[m])) / MM, 4),
            "thickness_p90_mm": round(float(np.quantile(th[m], 0.9)) / MM, 4),
            "thickness_max_mm": round(float(th[m].max()) / MM, 4),
            "nominal_thickness_mm": round(float(th_reg[code]) / MM, 4),
            "modulus_pa": float(mo_reg[code]),
            "tissue_depth_median_mm": round(float(np.median(dep[m])) / MM, 4),
            "cap_binds_fraction": round(float(binds[m].mean()), 4),
            "cap_halves_fraction": round(float((th[m] < 0.5 * nom[m]).mean()), 4),
        }
    wall = region != REGION_NAMES.index("outer")
    return {
        "rule_version": MUCOSA_VERSION,
        "cap_fraction": CAP_FRACTION,
        "min_thickness_m": MIN_THICKNESS,
        "blend_sigma_m": BLEND_SIGMA,
        "valve_x_m": float(arrays["depths"][0]),
        "valve_x_source": str(arrays["depth_sources"][0]),
        "choana_x_m": float(arrays["depths"][1]),
        "choana_x_source": str(arrays["depth_sources"][1]),
        "wall_nodes": int(wall.sum()),
        "cap_binds_fraction": round(float(binds[wall].mean()), 4) if wall.any() else 0.0,
        "cap_halves_fraction": round(float((th[wall] < 0.5 * nom[wall]).mean()), 4) if wall.any() else 0.0,
        "below_resolution_fraction": round(float((CAP_FRACTION * dep[wall] < MIN_THICKNESS).mean()), 5)
        if wall.any()
        else 0.0,
        "thickness_median_mm": round(float(np.median(th[wall])) / MM, 4) if wall.any() else None,
        "regions": regions,
        "sources": {
            "thickness": "Saunders et al. 1995 (septum, valve, floor, turbinates); elsewhere 1 mm",
            "modulus": MODULUS_SOURCE,
        },
    }


def uniform_summary(thickness: float, modulus: float, note: str) -> dict:
    """The summary of a field with uniform mucosa values (the analytic fields)."""
    return {
        "rule_version": MUCOSA_VERSION,
        "uniform": True,
        "thickness_m": float(thickness),
        "modulus_pa": float(modulus),
        "note": note,
        "sources": {"thickness": "the mucosa law's default (1 mm)", "modulus": MODULUS_SOURCE},
    }


_CODE_HASH = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def attach(field, meta: dict, focus: np.ndarray | None = None) -> dict:
    """Compute (or load from the cache) the mucosa map of a GridField and attach it
    (:meth:`GridField.set_tissue`); sets and returns ``field.mucosa_summary``. Cached by the grid's
    distance values, the focus and the rule's inputs (landmarks, overrides, :data:`MUCOSA_VERSION`)."""
    payload = {
        "grid": hashlib.sha256(np.ascontiguousarray(field.values).tobytes()).hexdigest(),
        "origin": [float(c) for c in field.origin],
        "spacing": field.spacing,
        "focus": None
        if focus is None
        else hashlib.sha256(np.ascontiguousarray(focus, dtype="<f8").tobytes()).hexdigest(),
        "rule": _rule_inputs(meta),
        "version": MUCOSA_VERSION,
        "code": _CODE_HASH,  # any change to this module's rule recomputes the maps
        "constants": [CAP_FRACTION, MIN_THICKNESS, BLEND_SIGMA, FACING, FLOOR_BAND, SEPTUM_BAND, VALVE_HALF],
        "regions": {k: v[:2] for k, v in REGIONS.items()},
    }
    arrays = cached_arrays("mucosa", cache_key(payload), lambda: compute_map(field, meta, focus))
    if "modulus_uniform" in arrays:
        modulus = np.full(field.shape, float(arrays["modulus_uniform"][0]), dtype=np.float32)
    else:
        modulus = arrays["modulus"]
    field.set_tissue(arrays["thickness"], modulus)
    field.mucosa_summary = summary(arrays)
    return field.mucosa_summary
