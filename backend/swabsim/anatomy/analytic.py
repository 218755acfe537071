"""Closed-form test anatomies (half-space wall, bent tube, narrowing tube) with the same metadata
shape as the meshed ones, so every command and study runs on them."""

from __future__ import annotations

import numpy as np

from ..physics.fields import BentTubeField, HalfSpaceField, NarrowTubeField
from .base import Anatomy

__all__ = ["analytic_anatomies"]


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
    f = HalfSpaceField(point=(wall_x, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))
    return Anatomy("halfspace", meta, {"analytic": lambda: f}, default_field="analytic")


def _bent_tube() -> Anatomy:
    f = BentTubeField()
    end = f.centreline_end()
    meta = _meta(
        "bent_tube",
        _disc([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], (2.5e-3, 2.5e-3)),
        _disc(end - 0.01 * f.exit_direction(), -f.exit_direction(), (2.5e-3, 2.5e-3)),
        "analytic: 4 mm radius tube, 15 deg bend of radius 80 mm after 30 mm, 40 mm exit",
    )
    return Anatomy("bent_tube", meta, {"analytic": lambda: f}, default_field="analytic")


def _narrow_tube() -> Anatomy:
    f = NarrowTubeField()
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
