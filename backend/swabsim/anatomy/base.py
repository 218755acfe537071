"""What the rest of swabsim knows of an anatomy: ellipses, metadata, a collision field and a target."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..physics.contact import MUCOSA_MODULUS, MUCOSA_THICKNESS
from ..physics.fields import CollisionField, EllipseTarget, Target
from .mucosa import uniform_summary

__all__ = ["Anatomy", "Ellipse"]


@dataclass(frozen=True)
class Ellipse:
    """A planar elliptical patch: ``center + a*axes[0] + b*axes[1]`` with ``(a/sa)^2 + (b/sb)^2 <= 1``.

    center (3,) m; normal (3,) unit; axes (2, 3) orthonormal in-plane; semi_axes (2,) m.
    """

    center: tuple[float, float, float]
    normal: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], tuple[float, float, float]]
    semi_axes: tuple[float, float]

    @classmethod
    def from_dict(cls, d: dict) -> Ellipse:
        return cls(
            center=tuple(map(float, d["center"])),
            normal=tuple(map(float, d["normal"])),
            axes=tuple(tuple(map(float, a)) for a in d["axes"]),
            semi_axes=tuple(map(float, d["semi_axes"])),
        )

    def to_dict(self) -> dict:
        return {
            "center": list(self.center),
            "normal": list(self.normal),
            "axes": [list(a) for a in self.axes],
            "semi_axes": list(self.semi_axes),
        }

    def point(self, uv) -> np.ndarray:
        """In-disk coordinates uv (..., 2), |uv| <= 1 -> points (..., 3)."""
        uv = np.asarray(uv, dtype=float)
        ax = np.asarray(self.axes)
        sa = np.asarray(self.semi_axes)
        return np.asarray(self.center) + (uv * sa) @ ax

    def coords(self, points) -> np.ndarray:
        """Inverse of :meth:`point` for points in the plane (the normal offset is dropped)."""
        rel = np.asarray(points, dtype=float) - np.asarray(self.center)
        return (rel @ np.asarray(self.axes).T) / np.asarray(self.semi_axes)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points uniform in the patch (area-uniform), (n, 3)."""
        r = np.sqrt(rng.random(n))
        t = 2 * np.pi * rng.random(n)
        return self.point(np.stack([r * np.cos(t), r * np.sin(t)], axis=1))

    def contains(self, points, tol: float = 1e-9) -> np.ndarray:
        """Whether points lie in the patch (in-plane test; the normal offset must be within 1 mm)."""
        pts = np.atleast_2d(points)
        uv = self.coords(pts)
        off = np.abs((pts - np.asarray(self.center)) @ np.asarray(self.normal))
        return ((uv**2).sum(-1) <= 1.0 + tol) & (off <= 1e-3)


@dataclass
class Anatomy:
    """A nasal cavity (or a test geometry) in its clinical frame, SI units.

    ``metadata`` holds the JSON of ``swabsim anatomy show`` (name, units, provenance, side, nostril,
    target, palate_plane, septum_plane, columella, ala, reached, ...). Fields are built lazily by
    ``field_factories`` and kept: ``field("grid")`` for the fast signed-distance grid, ``"exact"`` for
    the python-fcl surface query, ``"analytic"`` for closed-form test geometries.
    """

    name: str
    metadata: dict[str, Any]
    field_factories: dict[str, Callable[[], CollisionField]]
    default_field: str = "grid"
    mesh_path: str | None = None
    _fields: dict[str, CollisionField] = field(default_factory=dict, repr=False)

    @property
    def nostril(self) -> Ellipse:
        return Ellipse.from_dict(self.metadata["nostril"])

    @property
    def target_ellipse(self) -> Ellipse:
        return Ellipse.from_dict(self.metadata["target"])

    @property
    def field_kinds(self) -> list[str]:
        return list(self.field_factories)

    def field(self, kind: str | None = None) -> CollisionField:
        kind = kind or self.default_field
        if kind not in self.field_factories:
            raise ValueError(f"field: anatomy {self.name!r} has no {kind!r} field (has {self.field_kinds})")
        if kind not in self._fields:
            self._fields[kind] = self.field_factories[kind]()
        return self._fields[kind]

    def mucosa_summary(self, kind: str | None = None) -> dict:
        """The mucosa map of field ``kind`` (default field), summarised per region
        (:func:`swabsim.anatomy.mucosa.summary`); a field without a map: the mucosa law's defaults."""
        f = self.field(kind)
        s = getattr(f, "mucosa_summary", None)
        if s is None:
            s = uniform_summary(MUCOSA_THICKNESS, MUCOSA_MODULUS, "no map: the mucosa law's defaults")
        return s

    def target(self) -> Target:
        e = self.target_ellipse
        tol = float(self.metadata.get("reached", {}).get("tolerance_m", 2e-3))
        return EllipseTarget(center=e.center, axes=e.axes, semi_axes=e.semi_axes, tolerance=tol)
