"""A label volume's voxel mask as a closed triangle surface: marching cubes (scikit-image), made
manifold where air touches across a voxel edge or corner, Taubin smoothing (trimesh), decimation to a
face budget (manifold3d ``simplify``), field-of-view openings cut, vertices in patient LPS mm."""

from __future__ import annotations

import time

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from . import meshops

__all__ = ["DEFAULT_FACE_BUDGET", "surface_of_mask"]

DEFAULT_FACE_BUDGET = 250_000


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
    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0) + 1
    crop = np.pad(mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]], 1)
    t0 = time.perf_counter()
    verts, faces, _, _ = marching_cubes(crop.astype(np.float32), level=0.5, allow_degenerate=False)
    info = {}
    if _nonmanifold_edges(faces):
        # two voxels of air that touch along an edge only: marching cubes joins their sheets at that
        # edge (four faces on one edge); one of the two empty voxels of each such 2 x 2 block is made air
        crop, added = _fill_diagonal_gaps(crop)
        info["filled_diagonal_voxels"] = added
        verts, faces, _, _ = marching_cubes(crop.astype(np.float32), level=0.5, allow_degenerate=False)
    info.update({"marching_cubes_faces": len(faces), "marching_cubes_s": round(time.perf_counter() - t0, 2)})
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
    info["faces"] = len(f)
    return v, np.ascontiguousarray(f, dtype=np.int64), info


def _nonmanifold_edges(faces) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, _, _, counts = meshops.unique_rows(e)
    return int((counts > 2).sum())


def _fill_diagonal_gaps(m: np.ndarray, rounds: int = 4) -> tuple[np.ndarray, int]:
    """Fill, in every 2 x 2 block of every axis-aligned plane, one empty voxel where air touches air
    across the diagonal only (the configuration that makes marching cubes non-manifold)."""
    m = m.copy()
    added = 0
    for _ in range(rounds):
        n0 = added
        for ax in range(3):
            a, b = [x for x in range(3) if x != ax]
            sl = [slice(None)] * 3

            def v(da, db, _a=a, _b=b, _sl=sl):
                q = list(_sl)
                q[_a] = slice(da, m.shape[_a] - 1 + da)
                q[_b] = slice(db, m.shape[_b] - 1 + db)
                return tuple(q)

            p00, p11, p01, p10 = m[v(0, 0)], m[v(1, 1)], m[v(0, 1)], m[v(1, 0)]
            diag = p00 & p11 & ~p01 & ~p10
            anti = p01 & p10 & ~p00 & ~p11
            if diag.any():
                m[v(0, 1)] |= diag
                added += int(diag.sum())
            if anti.any():
                m[v(0, 0)] |= anti
                added += int(anti.sum())
        if added == n0:
            break
    return m, added


def _separate_coincident(v, f, info):
    """Distinct vertices at one position (pinches of marching cubes, where two sheets of air touch
    at a voxel corner) are moved 1e-4 voxel apart along their own normals, so that the importer's
    vertex merge does not join the sheets into a non-manifold edge."""
    q = np.round(v * 1e6)
    _, _, inv, cnt = meshops.unique_rows(q)
    dup = np.flatnonzero(cnt[inv] > 1)
    info["separated_pinch_vertices"] = len(dup)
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
