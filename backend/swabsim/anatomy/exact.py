"""The exact collision field: nearest point on the tissue surface by python-fcl (a BVH of the mesh).

``query`` asks fcl, point by point, for the nearest triangle (a sphere of radius 0 against the
BVH), recomputes the closest point on that triangle exactly, and signs the distance with the
angle-weighted pseudonormal of the closest feature (face, edge or vertex), which is an exact
inside/outside test for a closed mesh. The normal is the unit vector from the closest surface point
to the query point, flipped inside tissue (so it always points from tissue into air).

This is the reference ("the paper's nearest surface"). It loops over points in Python (fcl has no
batch distance query): about 25 us a point inside tissue, 150 us in the narrow lumen, 400 us far
outside the head. With a ``screen`` field (the anatomies use their grid), points that the screen puts
farther than ``screen_distance`` (5 mm) from the surface, where no swab can touch anything, take the
screen's value instead of an fcl query; within that distance every answer is exact.
"""

from __future__ import annotations

import numpy as np

from . import meshops

__all__ = ["ExactField", "bvh_object"]


def bvh_object(v: np.ndarray, f: np.ndarray):
    """An fcl.CollisionObject holding a BVH of the mesh (identity transform)."""
    import fcl  # on use: loading swabsim.anatomy stays light (see the package docstring)

    model = fcl.BVHModel()
    model.beginModel(len(v), len(f))
    model.addSubModel(np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int32))
    model.endModel()
    return fcl.CollisionObject(model, fcl.Transform())


class ExactField:
    """Signed distance to a closed, outward-oriented tissue surface; positive outside it (air)."""

    def __init__(self, v: np.ndarray, f: np.ndarray, screen=None, screen_distance: float = 5e-3):
        import fcl  # on use, as above

        self.screen = screen
        self.screen_distance = float(screen_distance)
        self.vertices = np.asarray(v, dtype=np.float64)
        self.faces = np.asarray(f, dtype=np.int64)
        self._mesh = bvh_object(self.vertices, self.faces)
        self._request = fcl.DistanceRequest(enable_nearest_points=True)
        self._pn = meshops.PseudoNormals(self.vertices, self.faces)
        self._fcl = fcl

    def nearest_faces(self, points: np.ndarray) -> np.ndarray:
        """(P,) index of the triangle nearest to each point."""
        fcl = self._fcl
        out = np.empty(len(points), dtype=np.int64)
        # a probe per call: the API serves clearance queries from several threads at once
        probe = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform())
        mesh, req = self._mesh, self._request
        for i, p in enumerate(np.asarray(points, dtype=np.float64)):
            probe.setTranslation(p)
            res = fcl.DistanceResult()
            fcl.distance(mesh, probe, req, res)
            out[i] = res.b1
        return out

    def query(self, points):
        """points (P, 3) -> (signed distance (P,), normal (P, 3))."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if len(p) == 0:
            return np.zeros(0), np.zeros((0, 3))
        if self.screen is not None:
            d_s, n_s = self.screen.query(p)
            near = np.abs(d_s) <= self.screen_distance
            if not near.all():
                d_s, n_s = np.array(d_s, dtype=float), np.array(n_s, dtype=float)
                if near.any():
                    d_s[near], n_s[near] = self._exact(p[near])
                return d_s, n_s
        return self._exact(p)

    def _exact(self, p):
        tri = self.nearest_faces(p)
        v, f = self.vertices, self.faces
        q, region = meshops.closest_on_triangles(p, v[f[tri, 0]], v[f[tri, 1]], v[f[tri, 2]])
        rel = p - q
        d = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        pn = self._pn.of(tri, region)
        sign = np.where(np.einsum("ij,ij->i", rel, pn) >= 0, 1.0, -1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = sign[:, None] * rel / d[:, None]
        on_surface = d < 1e-12
        if on_surface.any():
            normal[on_surface] = pn[on_surface]
        return sign * d, normal
