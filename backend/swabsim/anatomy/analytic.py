"""Closed-form test anatomies (half-space wall, bent tube, narrowing tube) with the same metadata
shape as the meshed ones, so every command and study runs on them.

Their fields carry a uniform mucosa (``mucosa_thickness`` m, ``mucosa_modulus`` Pa, ``query_tissue``):
the mucosa law's defaults, 1 mm and 250 kPa (:mod:`swabsim.anatomy.mucosa`). The tissue around these
tubes and behind the wall is unbounded (no medial axis within reach), so no cap applies. They are
subclasses of the physics fields with the same distance, normal and ``kernel_spec``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics.contact import MUCOSA_MODULUS, MUCOSA_THICKNESS
from ..physics.fields import BentTubeField, HalfSpaceField, NarrowTubeField
from .base import Anatomy
from .mucosa import uniform_summary

__all__ = ["MucosaBentTube", "MucosaHalfSpace", "MucosaNarrowTube", "analytic_anatomies"]


class _UniformMucosa:
    """A uniform mucosa on an analytic field (mixin of frozen dataclasses with the two attributes)."""

    mucosa_thickness: float
    mucosa_modulus: float

    def query_tissue(self, points) -> tuple[np.ndarray, np.ndarray]:
        """points (P, 3) -> (thickness (P,) m, modulus (P,) Pa): the uniform values."""
        n = len(np.asarray(points, dtype=float).reshape(-1, 3))
        return np.full(n, float(self.mucosa_thickness)), np.full(n, float(self.mucosa_modulus))

    @property
    def mucosa_summary(self) -> dict:
        return uniform_summary(
            self.mucosa_thickness, self.mucosa_modulus, "analytic field: uniform (unbounded tissue, no cap)"
        )


@dataclass(frozen=True)
class MucosaHalfSpace(_UniformMucosa, HalfSpaceField):
    mucosa_thickness: float = MUCOSA_THICKNESS
    mucosa_modulus: float = MUCOSA_MODULUS


@dataclass(frozen=True)
class MucosaBentTube(_UniformMucosa, BentTubeField):
    mucosa_thickness: float = MUCOSA_THICKNESS
    mucosa_modulus: float = MUCOSA_MODULUS


@dataclass(frozen=True)
class MucosaNarrowTube(_UniformMucosa, NarrowTubeField):
    mucosa_thickness: float = MUCOSA_THICKNESS
    mucosa_modulus: float = MUCOSA_MODULUS


def _disc(center, normal, semi):
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a0 = np.cross(helper, n)
    a0 /= np.linalg.norm(a0)
    a1 = np.cross(n, a0)
    return {
        "center": [float(c) for c in center],
        "normal": n.tolist(),
        "axes": [a0.tolist(), a1.tolist()],
        "semi_axes": [float(semi[0]), float(semi[1])],
    }


def _meta(name, nostril, target, provenance):
    return {
        "name": name,
        "units": "m",
        "provenance": provenance,
        "side": "n/a",
        "kind": "analytic",
        "nostril": nostril,
        "target": target,
        "palate_plane": {"point": [0.0, 0.0, -4e-3], "normal": [0.0, 0.0, 1.0]},
        "septum_plane": {"point": [0.0, 4e-3, 0.0], "normal": [0.0, -1.0, 0.0]},
        "columella": [0.0, 2e-3, 0.0],
        "ala": [0.0, -2e-3, 0.0],
        "reached": {"rule": "tip within tolerance of the target patch", "tolerance_m": 2e-3},
    }


def _halfspace() -> Anatomy:
    wall_x = 0.05
    meta = _meta(
        "halfspace",
        _disc([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], (2e-3, 2e-3)),
        # target beyond the wall: never reached (a pushing-against-a-wall test bed)
        _disc([wall_x + 0.01, 0.0, 0.0], [-1.0, 0.0, 0.0], (2e-3, 2e-3)),
        "analytic: tissue fills x > 0.05 m",
    )
    f = MucosaHalfSpace(point=(wall_x, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    return Anatomy("halfspace", meta, {"analytic": lambda: f}, default_field="analytic")


def _bent_tube() -> Anatomy:
    f = MucosaBentTube()
    end = f.centreline_end()
    meta = _meta(
        "bent_tube",
        _disc([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], (2.5e-3, 2.5e-3)),
        _disc(end - 0.01 * f.exit_direction(), -f.exit_direction(), (2.5e-3, 2.5e-3)),
        "analytic: 4 mm radius tube, 15 deg bend of radius 80 mm after 30 mm, 40 mm exit",
    )
    return Anatomy("bent_tube", meta, {"analytic": lambda: f}, default_field="analytic")


def _narrow_tube() -> Anatomy:
    f = MucosaNarrowTube()
    meta = _meta(
        "narrow_tube",
        _disc([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], (2.5e-3, 2.5e-3)),
        _disc([0.09, 0.0, 0.0], [-1.0, 0.0, 0.0], (2.5e-3, 2.5e-3)),
        "analytic: 4 mm tube narrowing to 1.6 mm between 30 and 50 mm",
    )
    return Anatomy("narrow_tube", meta, {"analytic": lambda: f}, default_field="analytic")


def analytic_anatomies() -> dict:
    """name -> zero-argument constructor."""
    return {"halfspace": _halfspace, "bent_tube": _bent_tube, "narrow_tube": _narrow_tube}
