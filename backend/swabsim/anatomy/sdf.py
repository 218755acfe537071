"""The fast collision field: a signed-distance grid of the tissue, trilinear value and gradient normal.

Build (:func:`build_sdf`), for a closed outward-oriented tissue surface:

1. a regular grid (spacing ``voxel``) covering the tissue's bounding box plus ``pad`` on every side,
   so that **all tissue lies inside the grid**, with at least ``pad`` of air around it;
2. the shell: for every node within one voxel of the surface, the exact closest point (a scan over
   the triangles' bounding boxes, exact point-triangle distances) and the sign from the
   angle-weighted pseudonormal of the closest feature (exact for a closed mesh);
3. the sign elsewhere: the shell separates tissue from air (two neighbouring nodes on either side of
   the surface are both within one voxel of it), so every connected region off the shell takes the
   sign of the shell nodes that touch it;
4. the distance elsewhere: closest points propagated from the shell (those of the nearest shell
   node of the node and of its six neighbours, by the Euclidean distance transform), and, within
   ``band`` of the surface, exact distances to candidate triangles (those of the nearest shell nodes
   of the node and its six neighbours, then a second sweep over the neighbours' best triangles).
   Propagated distances are upper bounds of the true distance and exact for a flat wall. With a
   ``focus`` (the airway), the outer skin of the tissue block, far from any airway surface, keeps the
   propagated values (no swab gets there).

The loops over triangles and nodes (the shell scan, the propagation, the band sweeps) are compiled
(:mod:`swabsim.anatomy._sdf_kernels`, numba), with exact float64 closest points throughout.

Query (:class:`GridField`): nodes store the distance and the unit normal (the gradient of the exact
distance: the direction from the node's closest surface point, or the pseudonormal on the
surface); a query interpolates all four trilinearly and normalises, so the normal is continuous
and follows the exact one wherever that varies smoothly across a cell. It is pure
vectorised numpy: no Python loop over points. Outside the grid box (necessarily air, at least
``pad`` from tissue), the distance continues as ``d(clamp(p)) + |p - clamp(p)|`` with the normal of
the clamped point: positive, continuous, and never a contact for a swab thinner than ``pad``.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..physics._kernels import FIELD_GRID, grid_query
from ..physics.contact import MUCOSA_MODULUS, MUCOSA_THICKNESS
from . import meshops
from ._sdf_kernels import propagate, refine_band, shell_scan

__all__ = ["SDF_VERSION", "GridField", "GridSpec", "build_sdf"]

log = logging.getLogger(__name__)

SWEEPS = 2
SDF_VERSION = 3  # bump when the build algorithm changes (part of the cache key)


class GridSpec(dict):
    """Build parameters (a dict, so that it goes into the cache key as is). Lengths in m."""

    def __init__(
        self, voxel: float = 0.5e-3, pad: float = 3e-3, band: float = 4e-3, focus_radius: float = 8e-3
    ):
        if not (0.1e-3 <= voxel <= 2e-3):
            raise ValueError("voxel: must be in [0.1 mm, 2 mm]")
        if pad < 1.5e-3:
            raise ValueError("pad: must be >= 1.5 mm (more than the swab radius)")
        super().__init__(
            voxel=float(voxel),
            pad=float(pad),
            band=float(band),
            focus_radius=float(focus_radius),
            version=SDF_VERSION,
        )


def _shell(v, f, origin, shape, h):
    """Exact closest points for every node within ``h`` of the surface. Returns flat node ids (S,),
    distances (S,), closest points (S, 3), face ids (S,) and closest-feature region codes (S,).

    The compiled scan (:func:`swabsim.anatomy._sdf_kernels.shell_scan`) finds each node's nearest
    triangle; the closest point and its feature are then computed for those pairs only."""
    tri = np.ascontiguousarray(v[f], dtype=np.float64)
    a_all, b_all, c_all = tri[:, 0], tri[:, 1], tri[:, 2]
    fn = np.cross(b_all - a_all, c_all - a_all)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    n_nodes = int(np.prod(shape))
    best_d = np.full(n_nodes, np.inf)
    best_t = np.full(n_nodes, -1, dtype=np.int32)
    shell_scan(
        tri,
        np.ascontiguousarray(fn),
        np.asarray(origin, np.float64),
        np.asarray(shape, np.int64),
        float(h),
        best_d,
        best_t,
    )
    del best_d
    node = np.flatnonzero(best_t >= 0)
    tid = best_t[node]
    del best_t
    p = _node_points(node, origin, shape, h)
    q, region = meshops.closest_on_triangles(p, a_all[tid], b_all[tid], c_all[tid])  # float64: slivers
    d = np.sqrt(((p - q) ** 2).sum(axis=1))
    return node, d, q, tid, region


def _node_points(ids, origin, shape, h):
    k = ids % shape[2]
    j = (ids // shape[2]) % shape[1]
    i = ids // (shape[1] * shape[2])
    return origin + h * np.stack([i, j, k], axis=1).astype(np.float64)


def _shifted(a, axis, step):
    """``a`` shifted by one node along ``axis``: out[i] = a[i + step] (the edge node repeats)."""
    out = np.empty_like(a)
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    edge = [slice(None)] * a.ndim
    if step > 0:
        src[axis], dst[axis], edge[axis] = slice(1, None), slice(0, -1), slice(-1, None)
    else:
        src[axis], dst[axis], edge[axis] = slice(0, -1), slice(1, None), slice(0, 1)
    out[tuple(dst)] = a[tuple(src)]
    out[tuple(edge)] = a[tuple(edge)]
    return out


def build_sdf(
    v: np.ndarray, f: np.ndarray, spec: GridSpec | None = None, focus: np.ndarray | None = None
) -> dict:
    """Signed distance grid of the closed surface (v, f), positive outside it, as arrays for the
    cache: ``values`` (nx, ny, nz) float32, ``normals`` (nx, ny, nz, 3) float16, ``origin`` (3,),
    ``spacing`` (1,), ``stats`` (7,).

    ``focus`` (K, 3): where accuracy matters (the anatomies pass the airway's vertices). Band nodes
    whose nearest surface lies more than ``spec['focus_radius']`` from every focus point (the outer
    skin of the head) keep the propagated distance (an upper bound, within about 0.1 mm) instead of
    the exact sweeps. None: exact everywhere in the band."""
    spec = spec or GridSpec()
    t0 = time.perf_counter()
    h = spec["voxel"]
    lo = v.min(axis=0) - spec["pad"]
    hi = v.max(axis=0) + spec["pad"]
    # a fixed irrational sub-voxel offset keeps grid nodes off the (often round) mesh coordinates
    origin = np.floor(lo / h) * h - 0.3819660113 * h
    shape = tuple(int(np.ceil((hi[i] - origin[i]) / h)) + 1 for i in range(3))
    n_nodes = int(np.prod(shape))

    # 1. the shell, exactly
    s_node, s_dist, s_q, s_tri, s_region = _shell(v, f, origin, shape, h)
    pn = meshops.PseudoNormals(v, f)
    s_pts = _node_points(s_node, origin, shape, h)
    s_pn = pn.of(s_tri, s_region)
    s_rel = s_pts - s_q
    s_sign = np.where(np.einsum("ij,ij->i", s_rel, s_pn) >= 0, 1.0, -1.0)
    normals = np.zeros((n_nodes, 3), dtype=np.float32)
    close = s_dist < 1e-3 * h
    s_norm = s_sign[:, None] * s_rel / np.where(close, 1.0, s_dist)[:, None]
    s_norm[close] = s_pn[close]
    normals[s_node] = s_norm
    del s_pn, s_rel, s_norm
    t1 = time.perf_counter()

    # 2. the sign of every region off the shell, by a vote of the shell nodes touching it
    shell = np.zeros(n_nodes, dtype=bool)
    shell[s_node] = True
    shell = shell.reshape(shape)
    labels, n_lab = ndimage.label(~shell)
    sign_grid = np.zeros(n_nodes)
    sign_grid[s_node] = s_sign
    sign_grid = sign_grid.reshape(shape)
    acc = np.zeros(shape)
    for ax in range(3):
        for step in (1, -1):
            acc += _shifted(sign_grid, ax, step)
    del sign_grid
    touch = (acc != 0) & ~shell
    votes = np.zeros(n_lab + 1)
    np.add.at(votes, labels[touch], acc[touch])
    region_sign = np.where(votes >= 0, 1.0, -1.0)
    del acc, touch
    t2 = time.perf_counter()

    # 3. distances off the shell. Far from the surface: the closest point of the nearest shell node
    # (upper bound, exact for a flat wall). Within the band: exact distances to candidate triangles,
    # first those of the nearest shell nodes of the node and of its six neighbours, then (a second
    # sweep) the best triangles found for the six neighbours.
    _, ind = ndimage.distance_transform_edt(~shell, return_indices=True)
    nearest = (ind[0].astype(np.int64) * shape[1] + ind[1]) * shape[2] + ind[2]
    del ind
    shell_id = np.full(n_nodes, -1, dtype=np.int64)
    shell_id[s_node] = np.arange(len(s_node))
    near_sid = shell_id[nearest.ravel()]
    del nearest, shell_id
    values = np.empty(n_nodes)
    values[s_node] = s_sign * s_dist
    flat_labels = labels.ravel()
    flat_shell = shell.ravel()
    tri = np.ascontiguousarray(v[f], dtype=np.float64)
    best_tri = np.full(n_nodes, -1, dtype=np.int32)
    best_tri[s_node] = s_tri
    # every node off the shell: the propagated closest point (far nodes keep it)
    inband = np.zeros(n_nodes, dtype=bool)
    propagate(
        flat_shell,
        near_sid,
        s_q,
        region_sign,
        flat_labels,
        origin.astype(np.float64),
        np.asarray(shape, np.int64),
        float(h),
        float(spec["band"] + h),
        values,
        normals,
        inband,
    )
    band_ids = np.flatnonzero(inband)
    del inband
    near_tri = s_tri[near_sid].astype(np.int32)
    del near_sid
    if focus is not None and len(band_ids):
        tree = cKDTree(np.asarray(focus, float))
        relevant = np.zeros(len(f), dtype=bool)
        for probe in (v[f[:, 0]], v[f[:, 1]], v[f[:, 2]], (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]) / 3.0):
            relevant |= np.isfinite(tree.query(probe, distance_upper_bound=spec["focus_radius"])[0])
        band_ids = band_ids[relevant[near_tri[band_ids]]]  # the others keep the propagated values
    band_count = len(band_ids)  # refined exactly
    for sweep in range(SWEEPS):
        source = near_tri if sweep == 0 else best_tri
        new_best = np.empty(len(band_ids), dtype=np.int32)
        todo = np.ones(len(band_ids), dtype=bool)
        sign = region_sign[flat_labels[band_ids]]
        refine_band(
            band_ids,
            source,
            np.asarray(shape, np.int64),
            origin.astype(np.float64),
            float(h),
            tri,
            sign,
            values,
            normals,
            new_best,
            sweep > 0,
            todo,
        )
        best_tri[band_ids] = new_best
        band_ids = band_ids[todo]  # the next sweep: only where something changed
        if len(band_ids) == 0:
            break
    t3 = time.perf_counter()
    stats = np.array(
        [t1 - t0, t2 - t1, t3 - t2, t3 - t0, float(len(s_node)), float(band_count), float(n_lab)]
    )
    log.info("sdf grid %s built in %.1f s (%d shell nodes)", shape, t3 - t0, len(s_node))
    return {
        "values": values.reshape(shape).astype(np.float32),
        "normals": normals.reshape(*shape, 3).astype(np.float16),
        "origin": origin.astype(np.float64),
        "spacing": np.array([h]),
        # shell_s, sign_s, distance_s, total_s, shell_nodes, band_nodes, regions
        "stats": stats,
    }


class GridField:
    """Signed distance grid field (``swabsim.physics.fields.CollisionField``).

    values (nx, ny, nz) m at nodes ``origin + spacing * (i, j, k)``; positive in air.

    Node table (what :meth:`kernel_spec` hands the engine): float32 (N, 4) of distance and normal
    xyz, or, once a mucosa map is attached (``thickness`` and ``modulus`` given, or
    :meth:`set_tissue`), (N, 6) with the mucosa thickness (m) and modulus (Pa) of each node as
    columns 4 and 5 (:mod:`swabsim.anatomy.mucosa`). Columns 0-3 are the same either way, so the
    distance and the normal (and every paper-law result) do not depend on the map."""

    def __init__(
        self,
        values: np.ndarray,
        origin,
        spacing: float,
        normals: np.ndarray | None = None,
        thickness: np.ndarray | None = None,
        modulus: np.ndarray | None = None,
    ):
        values = np.asarray(values, dtype=np.float32)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError("values: must be a 3-D grid with at least 2 nodes per axis")
        h = float(spacing)
        if normals is None:  # the gradient by central differences
            g = np.gradient(values.astype(np.float64), h)
            normals = np.stack(g, axis=-1)
        elif normals.shape != (*values.shape, 3):
            raise ValueError("normals: must have shape values.shape + (3,)")
        table = np.empty((*values.shape, 4), dtype=np.float32)
        table[..., 0] = values
        table[..., 1:] = normals
        self.shape = values.shape
        self.spacing = h
        self.origin = np.asarray(origin, dtype=np.float64)
        self._table = table.reshape(-1, 4)
        self._inv_h = 1.0 / h
        self._origin_scaled = self.origin / h
        self._qmax = np.array(values.shape, dtype=np.float64) - 1.0 - 1e-9
        _, ny, nz = values.shape
        self._strides_f = np.array([ny * nz, nz, 1], dtype=np.float64)
        self._offsets = np.array(
            [di * ny * nz + dj * nz + dk for di in (0, 1) for dj in (0, 1) for dk in (0, 1)], dtype=np.intp
        )
        self.values = values
        self.mucosa_summary: dict | None = None  # set by swabsim.anatomy.mucosa.attach
        if (thickness is None) != (modulus is None):
            raise ValueError("thickness: give both thickness and modulus, or neither")
        if thickness is not None:
            self.set_tissue(thickness, modulus)

    @property
    def has_tissue(self) -> bool:
        """Whether a mucosa map is attached (the node table has 6 columns)."""
        return self._table.shape[1] == 6

    def set_tissue(self, thickness: np.ndarray, modulus: np.ndarray) -> None:
        """Attach a mucosa map: thickness (m) and modulus (Pa) per node, each of shape ``self.shape``,
        finite and > 0. The node table becomes (N, 6); its distance and normal columns are unchanged."""
        cols = []
        for name, arr in (("thickness", thickness), ("modulus", modulus)):
            a = np.asarray(arr, dtype=np.float32)
            if a.shape != self.shape:
                raise ValueError(f"{name}: must have the grid's shape {self.shape}, got {a.shape}")
            if not (np.isfinite(a).all() and (a > 0).all()):
                raise ValueError(f"{name}: must be finite and > 0 at every node")
            cols.append(a.reshape(-1))
        table = np.empty((self._table.shape[0], 6), dtype=np.float32)
        table[:, :4] = self._table[:, :4]
        table[:, 4] = cols[0]
        table[:, 5] = cols[1]
        self._table = table

    @property
    def thickness(self) -> np.ndarray | None:
        """The mucosa thickness grid (m), shape ``self.shape``, or None without a map."""
        return self._table[:, 4].reshape(self.shape) if self.has_tissue else None

    @property
    def modulus(self) -> np.ndarray | None:
        """The mucosa modulus grid (Pa), shape ``self.shape``, or None without a map."""
        return self._table[:, 5].reshape(self.shape) if self.has_tissue else None

    def query_tissue(self, points) -> tuple[np.ndarray, np.ndarray]:
        """points (P, 3) -> (thickness (P,) m, modulus (P,) Pa) of the mucosa, trilinear over the
        nodes like the distance (points outside the box take the clamped point's values). Without a
        map: the mucosa law's defaults (swabsim.physics.contact.MUCOSA_THICKNESS, MUCOSA_MODULUS)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not self.has_tissue:
            return np.full(len(p), MUCOSA_THICKNESS), np.full(len(p), MUCOSA_MODULUS)
        out_h = np.empty(len(p))
        out_e = np.empty(len(p))
        for i in range(0, len(p), self._CHUNK):
            sl = slice(i, i + self._CHUNK)
            w8, base = self._weights(p[sl])
            corners = self._table[:, 4:6].take(base[:, None] + self._offsets, axis=0)  # (P, 8, 2)
            vals = (w8.reshape(-1, 1, 8) @ corners.astype(np.float64))[:, 0]
            out_h[sl] = vals[:, 0]
            out_e[sl] = vals[:, 1]
        return out_h, out_e

    def _weights(self, p):
        """Trilinear weights (P, 2, 2, 2) and base node ids (P,) of points (clamped onto the box)."""
        q = p * self._inv_h
        q -= self._origin_scaled
        qc = np.maximum(q, 0.0)
        np.minimum(qc, self._qmax, out=qc)
        i0 = np.floor(qc)
        w = np.empty((len(p), 3, 2))
        np.subtract(qc, i0, out=w[:, :, 1])
        np.subtract(1.0, w[:, :, 1], out=w[:, :, 0])
        base = (i0 @ self._strides_f).astype(np.intp)
        w8 = (w[:, 0, :, None, None] * w[:, 1, None, :, None]) * w[:, 2, None, None, :]
        return w8, base

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.origin, self.origin + self.spacing * (np.array(self.shape) - 1)])

    def kernel_spec(self):
        """For the engine's compiled loop: (kind, parameters, node table); the same trilinear kernel
        as :meth:`query` (swabsim.physics._kernels.field_query). The table is float32 (N, 4), or
        (N, 6) with the mucosa thickness (m) and modulus (Pa) when a map is attached."""
        _, ny, nz = self.shape
        par = np.concatenate([self._origin_scaled, self._qmax, [self._inv_h, ny, nz, self.spacing]])
        return FIELD_GRID, par, self._table

    _CHUNK = 4096  # points per pass: keeps the temporaries in cache for big batches

    def query(self, points):
        """points (P, 3) -> (distance (P,), normal (P, 3)); see the module docstring."""
        p = np.asarray(points, dtype=np.float64)
        if len(p) > self._CHUNK:
            parts = [self._query(p[i : i + self._CHUNK]) for i in range(0, len(p), self._CHUNK)]
            return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])
        return self._query(p)

    def _query(self, p):
        # compiled trilinear kernel (shared with the engine's kernels); numpy reference: _query_numpy
        p = np.ascontiguousarray(p, dtype=np.float64)
        dist = np.empty(len(p))
        normal = np.empty((len(p), 3))
        _, ny, nz = self.shape
        grid_query(
            p, self._table, self._origin_scaled, self._inv_h, self._qmax, ny, nz, self.spacing, dist, normal
        )
        return dist, normal

    def _query_numpy(self, p):
        q = p * self._inv_h
        q -= self._origin_scaled
        qc = np.maximum(q, 0.0)
        np.minimum(qc, self._qmax, out=qc)
        i0 = np.floor(qc)
        w = np.empty((len(p), 3, 2))  # per axis: (1 - f, f)
        np.subtract(qc, i0, out=w[:, :, 1])
        np.subtract(1.0, w[:, :, 1], out=w[:, :, 0])
        base = (i0 @ self._strides_f).astype(np.intp)
        corners = self._table[:, :4].take(base[:, None] + self._offsets, axis=0)  # (P, 8, 4)
        w8 = (w[:, 0, :, None, None] * w[:, 1, None, :, None]) * w[:, 2, None, None, :]
        out = (w8.reshape(-1, 1, 8) @ corners)[:, 0]  # (P, 4): distance and normal, interpolated
        g = out[:, 1:]
        gn = np.sqrt(np.einsum("ij,ij->i", g, g))
        if not gn.all():  # a critical point (the middle of a symmetric gap): any unit vector will do
            g[gn == 0] = (0.0, 0.0, 1.0)
            gn[gn == 0] = 1.0
        normal = g / gn[:, None]
        q -= qc  # the part outside the grid box, in voxels
        dist = out[:, 0] + self.spacing * np.sqrt(np.einsum("ij,ij->i", q, q))
        return dist, normal
