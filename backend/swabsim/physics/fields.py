"""Collision fields and arrival targets: the two things the engine asks of an anatomy.

A :class:`CollisionField` answers, for a batch of points, the signed distance to the tissue surface
(positive in air, negative inside tissue) and the outward unit normal (the gradient of that distance,
pointing from tissue into air). The engine turns it into a penetration depth ``r - distance`` for a
swab sphere of radius ``r``. The engine skips queries of points that provably stay clear, using
distance(now) >= distance(queried) - 2 |moved|: a field's distance must not grow faster than twice
the distance moved (true distances: 1; trilinear grids: at most sqrt 3), and must not jump (a
constant "far" value beyond some plane would hide the tissue behind it). Fields the compiled loop can
query itself offer ``kernel_spec()`` (see ``_kernels.field_query``); any other field is called from
Python each step, with the same results.

Frame: whatever frame the anatomy uses (metres). The analytic fields here are for tests, benchmarks
and ``--anatomy halfspace|bent_tube|narrow_tube``; mesh-based fields live in :mod:`swabsim.anatomy`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "BentTubeField",
    "CollisionField",
    "EllipseTarget",
    "HalfSpaceField",
    "NarrowTubeField",
    "PlaneTarget",
    "SlitField",
    "Target",
]


@runtime_checkable
class CollisionField(Protocol):
    """Signed distance to tissue and outward normal, for a batch of points."""

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """points (P, 3) m -> (distance (P,) m, positive in air; normal (P, 3) unit, tissue -> air)."""
        ...


@runtime_checkable
class Target(Protocol):
    """Decides when the swab tip has arrived."""

    def reached(self, tips: np.ndarray) -> np.ndarray:
        """tips (B, 3) m -> (B,) bool."""
        ...


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError("direction must be a finite non-zero vector")
    return v / n


@dataclass(frozen=True)
class HalfSpaceField:
    """Tissue fills ``{x : (x - point) . normal < 0}``; ``normal`` points into air."""

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (-1.0, 0.0, 0.0)

    def query(self, points):
        n = _unit(self.normal)
        d = (np.asarray(points) - np.asarray(self.point)) @ n
        return d, np.broadcast_to(n, (len(d), 3)).copy()


def _dist_to_segment(points, a, b):
    ab = b - a
    t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return closest


@dataclass(frozen=True)
class BentTubeField:
    """Air inside a circular tube of ``radius`` around a centreline; tissue outside, for ``x >= 0``.

    Centreline (in the x-z plane): straight along +x from the entrance (origin) for ``straight``
    metres, then a circular arc of ``bend_radius`` turning by ``bend_angle`` rad towards +z, then
    straight for ``exit_length``. For ``x < 0`` (in front of the "head") there is no tissue; the
    distance there is the true distance to the face x = 0 outside the entrance, so the field stays
    1-Lipschitz (a constant "far" value there let the engine's query skipping miss a tip entering
    the head from in front of it).
    """

    radius: float = 4e-3
    straight: float = 0.03
    bend_radius: float = 0.08
    bend_angle: float = np.deg2rad(15.0)
    exit_length: float = 0.04

    @cached_property
    def _pieces(self):
        a0 = np.zeros(3)
        a1 = np.array([self.straight, 0.0, 0.0])
        centre = a1 + np.array([0.0, 0.0, self.bend_radius])
        end_dir = np.array([np.cos(self.bend_angle), 0.0, np.sin(self.bend_angle)])
        a2 = centre + self.bend_radius * np.array([np.sin(self.bend_angle), 0.0, -np.cos(self.bend_angle)])
        a3 = a2 + self.exit_length * end_dir
        return a0, a1, centre, a2, a3

    def centreline_end(self) -> np.ndarray:
        return self._pieces[4]

    def exit_direction(self) -> np.ndarray:
        return np.array([np.cos(self.bend_angle), 0.0, np.sin(self.bend_angle)])

    def closest_centreline(self, points: np.ndarray) -> np.ndarray:
        a0, a1, centre, a2, a3 = self._pieces
        p = np.asarray(points, dtype=float)
        cands = [_dist_to_segment(p, a0, a1), _dist_to_segment(p, a2, a3)]
        # arc: angle measured in the x-z plane around `centre`, from the -z direction towards +x
        rel = p - centre
        ang = np.arctan2(rel[:, 0], -rel[:, 2])
        ang = np.clip(ang, 0.0, self.bend_angle)
        arc = centre + self.bend_radius * np.stack([np.sin(ang), np.zeros_like(ang), -np.cos(ang)], axis=1)
        # the arc lies in y = 0; the closest arc point for off-plane points keeps y = 0 (exact)
        cands.append(arc)
        cands = np.stack(cands)  # (3, P, 3)
        d2 = ((cands - p[None]) ** 2).sum(-1)
        return cands[np.argmin(d2, axis=0), np.arange(len(p))]

    def kernel_spec(self):
        """For the engine's compiled loop: (kind, parameters, table); see _kernels.field_query."""
        from ._kernels import FIELD_BENT_TUBE

        a0, a1, centre, a2, a3 = self._pieces
        par = np.concatenate([a0, a1, centre, a2, a3, [self.bend_radius, self.bend_angle, self.radius]])
        return FIELD_BENT_TUBE, par, None

    def query(self, points):
        from ._kernels import bent_tube_query  # compiled; same geometry as closest_centreline

        p = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        dist = np.empty(len(p))
        normal = np.empty((len(p), 3))
        a0, a1, centre, a2, a3 = self._pieces
        bent_tube_query(
            p, a0, a1, centre, a2, a3, self.bend_radius, self.bend_angle, self.radius, dist, normal
        )
        return dist, normal


@dataclass(frozen=True)
class NarrowTubeField:
    """Straight tube along +x whose radius narrows from ``radius`` to ``throat`` over
    ``[narrow_start, narrow_start + narrow_length]`` (a cosine profile) and widens back after.
    No tissue for ``x < 0`` (distance to the face there, as in BentTubeField). Distances are the radial
    gap (accurate for gentle tapers; gradient at most 1.07)."""

    radius: float = 4e-3
    throat: float = 1.6e-3
    narrow_start: float = 0.03
    narrow_length: float = 0.02
    axis_offset: tuple[float, float] = (0.0, 0.0)

    def radius_at(self, x):
        x = np.asarray(x, dtype=float)
        u = np.clip((x - self.narrow_start) / self.narrow_length, 0.0, 1.0)
        shape = 0.5 * (1.0 - np.cos(2.0 * np.pi * u))  # 0 -> 1 -> 0
        return self.radius - (self.radius - self.throat) * shape

    def _dradius(self, x):
        x = np.asarray(x, dtype=float)
        u = (x - self.narrow_start) / self.narrow_length
        inside = (u > 0.0) & (u < 1.0)
        return np.where(
            inside, -(self.radius - self.throat) * np.pi * np.sin(2.0 * np.pi * u) / self.narrow_length, 0.0
        )

    def query(self, points):
        p = np.asarray(points, dtype=float)
        y = p[:, 1] - self.axis_offset[0]
        z = p[:, 2] - self.axis_offset[1]
        rho = np.hypot(y, z)
        dist = self.radius_at(p[:, 0]) - rho
        safe = np.where(rho > 1e-12, rho, 1.0)
        grad = np.stack([self._dradius(p[:, 0]), -y / safe, -z / safe], axis=1)
        grad[rho <= 1e-12, 1:] = (0.0, 1.0)
        grad /= np.linalg.norm(grad, axis=1, keepdims=True)
        front = p[:, 0] < 0.0
        if front.any():  # in front of the head: the true distance to the face (see _face_distance)
            from ._kernels import _face_distance_many

            df, nf = _face_distance_many(
                np.ascontiguousarray(p[front, 0]),
                np.ascontiguousarray(y[front]),
                np.ascontiguousarray(z[front]),
                float(self.radius),
            )
            dist = np.where(front, 0.0, dist)
            dist[front] = df
            grad[front] = nf
        return dist, grad


@dataclass(frozen=True)
class SlitField:
    """Air |y| <= width / 2 between two planar walls for x >= 0 (tissue |y| > width / 2), free air in
    front of it (x < 0); exact signed distance (1-Lipschitz). A passage narrower than the swab when
    width < 2 r."""

    width: float = 1.9e-3

    def query(self, points):
        h = self.width / 2
        p = np.asarray(points, float).reshape(-1, 3)
        x, y = p[:, 0], p[:, 1]
        sy = np.where(y >= 0, 1.0, -1.0)
        gap = np.maximum(h - np.abs(y), 0.0)
        d = h - np.abs(y)
        n = np.zeros((len(p), 3))
        n[:, 1] = -sy
        front = x < 0
        df = np.sqrt(x**2 + gap**2)
        d[front] = df[front]
        nf = np.stack([x, -sy * gap, np.zeros_like(x)], 1) / np.maximum(df, 1e-300)[:, None]
        n[front] = nf[front]
        return d, n


@dataclass(frozen=True)
class PlaneTarget:
    """Reached when the tip has passed the plane ``(x - point) . normal >= 0``."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]

    def reached(self, tips):
        return (np.atleast_2d(tips) - np.asarray(self.point)) @ _unit(self.normal) >= 0.0


@dataclass(frozen=True)
class EllipseTarget:
    """Reached when the tip comes within ``tolerance`` of the elliptical patch
    ``{center + a*axes[0] + b*axes[1] : (a/semi_axes[0])^2 + (b/semi_axes[1])^2 <= 1}``.

    The in-plane distance outside the ellipse uses radial clamping in normalised coordinates (exact
    for circles, within a few per cent for the patch shapes used here)."""

    center: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], tuple[float, float, float]]
    semi_axes: tuple[float, float]
    tolerance: float = 2e-3
    _basis: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        a0, a1 = (_unit(a) for a in self.axes)
        object.__setattr__(self, "_basis", np.stack([a0, a1, np.cross(a0, a1)]))

    def distance(self, tips) -> np.ndarray:
        rel = np.atleast_2d(tips) - np.asarray(self.center)
        loc = rel @ self._basis.T  # (B, 3): in-plane a, b and normal offset
        sa, sb = self.semi_axes
        q = np.hypot(loc[:, 0] / sa, loc[:, 1] / sb)
        scale = np.where(q > 1.0, 1.0 / np.maximum(q, 1e-300), 1.0)
        inplane = np.hypot(loc[:, 0] * (1 - scale), loc[:, 1] * (1 - scale))
        return np.hypot(inplane, loc[:, 2])

    def reached(self, tips):
        return self.distance(tips) <= self.tolerance

    def bound(self) -> tuple[np.ndarray, float]:
        """A sphere (center, radius) outside which the target is never reached (a cheap pre-test)."""
        return np.asarray(self.center, float), float(max(self.semi_axes) + self.tolerance) * 1.01
