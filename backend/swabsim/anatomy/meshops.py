"""Small mesh operations shared by the phantom generator, the import pipeline and the fields.

Pure functions on arrays: vertices ``(V, 3)`` float64 in metres, faces ``(F, 3)`` int64, outward
winding (counter-clockwise seen from outside). Booleans go through manifold3d in float64.
"""

from __future__ import annotations

import hashlib

import manifold3d
import numpy as np
from scipy.sparse import bmat, coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = [
    "PseudoNormals",
    "boolean",
    "boundary_loops",
    "canonical",
    "closest_on_triangles",
    "components",
    "fill_loop",
    "from_manifold",
    "loft",
    "mesh_sha256",
    "plane_section_loops",
    "polygon_area_moments",
    "signed_volume",
    "stl_bytes",
    "surface_area",
    "to_manifold",
]


def loft(
    rings: list[np.ndarray], cap_start: bool = True, cap_end: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Closed tube through ``rings`` (each (N, 3), same N, consistent order), capped by fans.

    A ring with N == 1 is a pole. Caps are fans around the ring centroid, so each capped ring must be
    star-shaped about its centroid. The result is oriented outward (by the sign of its volume).
    """
    n = max(len(r) for r in rings)
    verts: list[np.ndarray] = []
    starts = []
    count = 0
    for r in rings:
        r = np.asarray(r, dtype=float)
        if len(r) not in (1, n):
            raise ValueError("loft: every ring needs the same number of points (or 1 for a pole)")
        starts.append(count)
        verts.append(r)
        count += len(r)
    faces: list[np.ndarray] = []
    j = np.arange(n)
    jn = (j + 1) % n
    for k in range(len(rings) - 1):
        a, b = starts[k], starts[k + 1]
        la, lb = len(rings[k]), len(rings[k + 1])
        if la == n and lb == n:
            faces.append(np.stack([a + j, b + j, b + jn], 1))
            faces.append(np.stack([a + j, b + jn, a + jn], 1))
        elif la == 1 and lb == n:
            faces.append(np.stack([np.full(n, a), b + j, b + jn], 1))
        elif la == n and lb == 1:
            faces.append(np.stack([a + j, np.full(n, b), a + jn], 1))
        else:
            raise ValueError("loft: two consecutive poles")
    for ring_index, flag, flip in ((0, cap_start, True), (len(rings) - 1, cap_end, False)):
        r = rings[ring_index]
        if not flag or len(r) == 1:
            continue
        c = count
        verts.append(np.asarray(r, float).mean(axis=0, keepdims=True))
        count += 1
        s = starts[ring_index]
        tri = (
            np.stack([np.full(n, c), s + jn, s + j], 1)
            if not flip
            else np.stack([np.full(n, c), s + j, s + jn], 1)
        )
        faces.append(tri)
    v = np.concatenate(verts)
    f = np.concatenate(faces).astype(np.int64)
    if signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def unique_rows(a: np.ndarray):
    """``np.unique(a, axis=0, return_index=True, return_inverse=True, return_counts=True)`` for a 2-D
    array: the same rows in the same lexicographic order, the first occurrence of each, by a stable
    lexsort (several times faster on large meshes). Floats: -0.0 is read as 0.0. Returns
    (rows, first, inverse, counts)."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        a = a + 0.0
    if len(a) == 0:
        z = np.zeros(0, dtype=np.int64)
        return a, z, z, z
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.empty(len(s), dtype=bool)
    new[0] = True
    new[1:] = (s[1:] != s[:-1]).any(axis=1)
    starts = np.flatnonzero(new)
    inv = np.empty(len(a), dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    counts = np.diff(np.r_[starts, len(s)])
    return s[starts], order[starts], inv, counts


def signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def surface_area(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def to_manifold(v: np.ndarray, f: np.ndarray):
    """(V, F) -> manifold3d.Manifold (float64). Raises ValueError naming manifold's status."""
    mesh = manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(v, dtype=np.float64),
        tri_verts=np.ascontiguousarray(f, dtype=np.uint64),
    )
    man = manifold3d.Manifold(mesh)
    status = man.status()
    if status != manifold3d.Error.NoError:
        raise ValueError(f"mesh is not an oriented closed 2-manifold (manifold3d: {status.name})")
    return man


def from_manifold(man) -> tuple[np.ndarray, np.ndarray]:
    mesh = man.to_mesh64()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    f = np.asarray(mesh.tri_verts, dtype=np.int64).copy()
    return v, f


def boolean(head, tail: list, op: str):
    """manifold3d batch boolean: op in {"add", "subtract", "intersect"}."""
    ops = {
        "add": manifold3d.OpType.Add,
        "subtract": manifold3d.OpType.Subtract,
        "intersect": manifold3d.OpType.Intersect,
    }
    return manifold3d.Manifold.batch_boolean([head, *tail], ops[op])


def canonical(v: np.ndarray, f: np.ndarray, decimals: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic representation: unreferenced vertices dropped, vertices sorted (x, y, z),
    each face rotated to start at its smallest index, faces sorted. Winding is preserved."""
    used = np.unique(f)
    v = np.round(v[used], decimals) + 0.0  # + 0.0 turns -0.0 into 0.0
    remap = np.full(int(f.max()) + 1, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    f = remap[f]
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    v = v[order]
    f = inv[f]
    roll = np.argmin(f, axis=1)
    idx = (roll[:, None] + np.arange(3)[None, :]) % 3
    f = np.take_along_axis(f, idx, axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return v, f


def mesh_sha256(v: np.ndarray, f: np.ndarray) -> str:
    """Hash of the geometry as stored (float64 vertices, int64 faces)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(v, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(f, dtype="<i8").tobytes())
    return h.hexdigest()


def stl_bytes(v: np.ndarray, f: np.ndarray, header: str = "swabsim") -> bytes:
    """Binary STL (float32, as the format requires), with a fixed header: byte-reproducible."""
    tri = v[f].astype("<f4")
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = (n / np.where(ln > 0, ln, 1.0)).astype("<f4")
    rec = np.zeros(len(f), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"] = n
    rec["v"] = tri
    head = header.encode("ascii")[:80].ljust(80, b" ")
    return head + np.uint32(len(f)).astype("<u4").tobytes() + rec.tobytes()


def components(f: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected-component label per face (faces sharing a vertex are connected), (F,)."""
    nf = len(f)
    rows = np.repeat(np.arange(nf), 3)
    graph = coo_matrix((np.ones(3 * nf), (rows, f.ravel())), shape=(nf, n_vertices)).tocsr()
    # faces + vertices bipartite graph
    full = bmat([[None, graph], [graph.T, None]]).tocsr()
    _, labels = connected_components(full, directed=False)
    lab = labels[:nf]
    _, lab = np.unique(lab, return_inverse=True)
    return lab


def boundary_loops(f: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of the edges used by exactly one face (open boundaries).

    Each loop follows the face winding (so filling it with a fan reversed closes the mesh with
    consistent orientation). Raises ValueError if the boundary is not a set of simple loops."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, _, inv, counts = unique_rows(key)
    single = counts[inv] == 1
    be = e[single]  # directed as in their face
    if len(be) == 0:
        return []
    nxt: dict[int, int] = {}
    for a, b in be:
        if int(a) in nxt:
            raise ValueError("open boundary is not a set of simple loops (a vertex with two outgoing edges)")
        nxt[int(a)] = int(b)
    loops = []
    seen: set[int] = set()
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start:
            if cur in seen or cur not in nxt:
                raise ValueError("open boundary is not a set of simple loops")
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def fill_loop(v: np.ndarray, loop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces closing one boundary loop with a fan around its centroid: (new vertex (1, 3), faces)."""
    c = v[loop].mean(axis=0, keepdims=True)
    idx = len(v)
    nxt = np.roll(loop, -1)
    # boundary edges run a -> b in their face; the cap must use b -> a
    faces = np.stack([np.full(len(loop), idx), nxt, loop], axis=1)
    return c, faces


def plane_section_loops(v: np.ndarray, f: np.ndarray, origin, normal) -> list[np.ndarray]:
    """Closed polylines (each (K, 3)) where the plane cuts a closed mesh."""
    import trimesh  # on use: loading swabsim.anatomy stays light (see the package docstring)

    mesh = trimesh.Trimesh(v, f, process=False)
    path = mesh.section(plane_origin=np.asarray(origin, float), plane_normal=np.asarray(normal, float))
    if path is None:
        return []
    return [np.asarray(d) for d in path.discrete if len(d) >= 4]


def polygon_area_moments(p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, centroid (2,) and second central moments [[Jxx, Jxy], [Jxy, Jyy]] / area of a closed
    polygon (K, 2) (first point may repeat at the end). Area is signed (counter-clockwise > 0)."""
    p = np.asarray(p, dtype=float)
    if np.allclose(p[0], p[-1]):
        p = p[:-1]
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = cr.sum() / 2.0
    if abs(a) < 1e-300:
        return 0.0, p.mean(axis=0), np.zeros((2, 2))
    cx = ((x + xn) * cr).sum() / (6 * a)
    cy = ((y + yn) * cr).sum() / (6 * a)
    ixx = ((y**2 + y * yn + yn**2) * cr).sum() / 12.0  # integral of y^2
    iyy = ((x**2 + x * xn + xn**2) * cr).sum() / 12.0  # integral of x^2
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cr).sum() / 24.0
    jxx = iyy / a - cx**2
    jyy = ixx / a - cy**2
    jxy = ixy / a - cx * cy
    return float(a), np.array([cx, cy]), np.array([[jxx, jxy], [jxy, jyy]])


# region codes of closest_on_triangles: which feature of the triangle holds the closest point
REGION_FACE, REGION_V0, REGION_V1, REGION_V2, REGION_E01, REGION_E12, REGION_E20 = range(7)


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, single: bool = False):
    """Closest points on triangles (a, b, c) to points p, all (M, 3): returns (q (M, 3), region (M,)).

    Ericson, Real-Time Collision Detection, 5.1.5, vectorised: the tests are applied in reverse order
    of precedence so that the first matching region of the sequential algorithm wins. ``single``:
    the tests run in float32 on coordinates relative to ``a`` (about 1e-10 m of error for millimetre
    triangles; twice as fast on large batches); the closest point is assembled in float64."""
    dt = np.float32 if single else np.float64
    ab = (b - a).astype(dt, copy=False)
    ac = (c - a).astype(dt, copy=False)
    ap = (p - a).astype(dt, copy=False)
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = ap - ab
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = ap - ac
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        den = np.where(den != 0, den, dt(1.0))
        v = vb / den
        w = vc / den
        region = np.full(len(p), REGION_FACE, dtype=np.int8)
        # edge b-c
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        t = (d4 - d3) / np.where(m, (d4 - d3) + (d5 - d6), 1.0)
        v = np.where(m, 1 - t, v)
        w = np.where(m, t, w)
        region[m] = REGION_E12
        # edge a-c
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = d2 / np.where(m, d2 - d6, 1.0)
        v = np.where(m, 0.0, v)
        w = np.where(m, t, w)
        region[m] = REGION_E20
        # vertex c
        m = (d6 >= 0) & (d5 <= d6)
        v = np.where(m, 0.0, v)
        w = np.where(m, 1.0, w)
        region[m] = REGION_V2
        # edge a-b
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = d1 / np.where(m, d1 - d3, 1.0)
        v = np.where(m, t, v)
        w = np.where(m, 0.0, w)
        region[m] = REGION_E01
        # vertex b
        m = (d3 >= 0) & (d4 <= d3)
        v = np.where(m, 1.0, v)
        w = np.where(m, 0.0, w)
        region[m] = REGION_V1
        # vertex a
        m = (d1 <= 0) & (d2 <= 0)
        v = np.where(m, 0.0, v)
        w = np.where(m, 0.0, w)
        region[m] = REGION_V0
    q = a + v[:, None].astype(np.float64) * (b - a) + w[:, None].astype(np.float64) * (c - a)
    return q, region


class PseudoNormals:
    """Angle-weighted pseudonormals of a closed, outward-oriented mesh (Baerentzen and Aanaes 2005):
    the sign of ``(p - q) . n`` at the closest point q is the inside/outside test."""

    def __init__(self, v: np.ndarray, f: np.ndarray):
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        fn = np.cross(b - a, c - a)
        ln = np.linalg.norm(fn, axis=1, keepdims=True)
        fn = fn / np.where(ln > 0, ln, 1.0)
        self.face = fn
        # vertex normals, weighted by the incident angle
        vn = np.zeros_like(v)
        for i in range(3):
            p0 = v[f[:, i]]
            e1 = v[f[:, (i + 1) % 3]] - p0
            e2 = v[f[:, (i + 2) % 3]] - p0
            cosang = np.einsum("ij,ij->i", e1, e2) / np.maximum(
                np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300
            )
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            np.add.at(vn, f[:, i], fn * ang[:, None])
        self.vertex = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        # edge normals: sum of the two incident face normals; edges (0-1, 1-2, 2-0) of every face
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        key = np.sort(e, axis=1)
        _, _, inv, _ = unique_rows(key)
        en = np.zeros((inv.max() + 1, 3))
        np.add.at(en, inv, np.concatenate([fn, fn, fn]))
        en /= np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300)
        self.face_edges = inv.reshape(3, -1).T  # (F, 3): edge ids of (0-1, 1-2, 2-0)
        self.edge = en
        self.faces = f

    def of(self, tri: np.ndarray, region: np.ndarray) -> np.ndarray:
        """Pseudonormals (M, 3) for closest features (triangle ids, region codes)."""
        out = self.face[tri].copy()
        f = self.faces[tri]
        for code, col in ((REGION_V0, 0), (REGION_V1, 1), (REGION_V2, 2)):
            m = region == code
            if m.any():
                out[m] = self.vertex[f[m, col]]
        for code, col in ((REGION_E01, 0), (REGION_E12, 1), (REGION_E20, 2)):
            m = region == code
            if m.any():
                out[m] = self.edge[self.face_edges[tri[m], col]]
        return out
