"""The parametric phantom: a deterministic adult nasal airway (both sides, meeting in the nasopharynx).

Geometry, in the clinical frame (metres): origin at the centre of the modelled nostril ellipse,
+x posterior and parallel to the nasal floor (palate), +z superior, +y = z x x, which is the
patient's RIGHT. For ``side="right"`` (the default) the septum is on the -y side of the nostril, so
medial is -y and lateral is +y; for ``side="left"`` medial is +y.

Construction (all by code, no random numbers):

- each nasal passage is a loft of coronal (x = const) cross-sections from the nostril (x = 0) to just
  behind the choana. A section is a superellipse-rounded region between a medial wall (the septum,
  planar) and a lateral wall whose distance from the septum varies with height; its parameters are
  keyframed along x (nostril ellipse, vestibule rising backwards, the slit-like internal valve, the
  tall main cavity, the choana) and interpolated monotonically (PCHIP);
- the inferior, middle and superior turbinates are elongated tilted-ellipse solids attached to the
  lateral wall, subtracted from the passage (leaving the meatuses lateral to and under them and the
  common meatus between them and the septum);
- the nasopharynx is a superellipsoid spanning both choanae; its posterior wall is nearly flat where
  the target patch lies;
- the union (manifold3d) is one watertight airway surface, closed at the two nostrils by the flat
  nostril caps (x = 0). The tissue around it is derived by :mod:`swabsim.anatomy.tissue`, exactly as
  for an imported airway.

Variation parameters (the population studies sample these): ``septal_deviation`` (+ toward the
modelled side) with its location and spread, ``turbinate_swelling`` (mucosal thickening of all
turbinates), ``valve_width`` and ``scale`` (everything, about the nostril centre).

One file of about 700 lines: the parameters, the shapes and their assembly are one generator, read
top to bottom, whose output the shipped meshes hold byte for byte (``generate_shipped``); its
private shapes (``_Passage``, ``_Turbinate``) have no other user.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.interpolate import PchipInterpolator

from . import meshops
from .tissue import TissueOptions

__all__ = [
    "GENERATOR_VERSION",
    "SHIPPED_VARIANTS",
    "Phantom",
    "PhantomParams",
    "generate_phantom",
    "generate_shipped",
    "metadata_json",
]

GENERATOR_VERSION = 1
MM = 1e-3


class PhantomParams(BaseModel):
    """Named dimensions of the phantom, metres (defaults: typical adult values)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    side: Literal["right", "left"] = Field("right", description="Modelled side (where the frame origin is).")
    scale: float = Field(1.0, ge=0.7, le=1.4, description="Overall scale about the nostril centre.")
    nostril_height: float = Field(
        14 * MM, ge=8 * MM, le=20 * MM, description="Nostril ellipse, vertical axis."
    )
    nostril_width: float = Field(
        9 * MM, ge=5 * MM, le=14 * MM, description="Nostril ellipse, medial-lateral axis."
    )
    columella_width: float = Field(7 * MM, ge=3 * MM, le=12 * MM, description="Between the two nostrils.")
    vestibule_depth: float = Field(15 * MM, ge=8 * MM, le=20 * MM, description="Nostril to the valve entry.")
    valve_x: float = Field(17 * MM, ge=12 * MM, le=24 * MM, description="Internal nasal valve, depth.")
    valve_width: float = Field(7 * MM, ge=2 * MM, le=12 * MM, description="Valve width at the floor.")
    valve_height: float = Field(18 * MM, ge=10 * MM, le=25 * MM, description="Valve slit height.")
    floor_width: float = Field(12 * MM, ge=8 * MM, le=16 * MM, description="Nasal floor width (per side).")
    cavity_height: float = Field(45 * MM, ge=35 * MM, le=55 * MM, description="Floor to roof.")
    septum_thickness: float = Field(3 * MM, ge=1.5 * MM, le=6 * MM, description="Septum, wall to wall.")
    common_meatus_gap: float = Field(
        2.5 * MM, ge=1 * MM, le=5 * MM, description="Inferior/middle turbinate to septum."
    )
    inferior_turbinate_start: float = Field(20 * MM, ge=15 * MM, le=35 * MM)
    inferior_turbinate_end: float = Field(65 * MM, ge=45 * MM, le=75 * MM)
    inferior_turbinate_floor_gap: float = Field(
        9 * MM, ge=1 * MM, le=14 * MM, description="Lower edge of the inferior turbinate above the floor."
    )
    middle_turbinate_start: float = Field(32 * MM, ge=20 * MM, le=45 * MM)
    middle_turbinate_end: float = Field(70 * MM, ge=50 * MM, le=76 * MM)
    middle_turbinate_floor_gap: float = Field(22 * MM, ge=16 * MM, le=30 * MM)
    superior_turbinate_start: float = Field(48 * MM, ge=35 * MM, le=60 * MM)
    superior_turbinate_end: float = Field(70 * MM, ge=55 * MM, le=76 * MM)
    choana_x: float = Field(
        72 * MM, ge=62 * MM, le=80 * MM, description="Choana (posterior end of the septum)."
    )
    choana_height: float = Field(25 * MM, ge=15 * MM, le=32 * MM)
    choana_width: float = Field(13 * MM, ge=8 * MM, le=18 * MM)
    posterior_wall_x: float = Field(
        95 * MM, ge=82 * MM, le=110 * MM, description="Posterior nasopharyngeal wall, depth."
    )
    nasopharynx_height: float = Field(30 * MM, ge=20 * MM, le=40 * MM)
    nasopharynx_width: float = Field(36 * MM, ge=24 * MM, le=50 * MM)
    septal_deviation: float = Field(
        0.0, ge=-6 * MM, le=6 * MM, description="Septal bulge, + toward the modelled side."
    )
    septal_deviation_x: float = Field(30 * MM, ge=8 * MM, le=70 * MM, description="Bulge centre, depth.")
    septal_deviation_z: float = Field(
        12 * MM, ge=0.0, le=40 * MM, description="Bulge centre above the floor."
    )
    septal_deviation_spread: float = Field(8 * MM, ge=3 * MM, le=25 * MM, description="Bulge Gaussian sigma.")
    turbinate_swelling: float = Field(
        0.0, ge=0.0, le=3 * MM, description="Mucosal thickening of the turbinates."
    )
    target_semi_axes: tuple[float, float] = Field(
        (6 * MM, 5 * MM), description="Target patch (vertical, lateral)."
    )
    slice_spacing: float = Field(1 * MM, ge=0.25 * MM, le=2 * MM, description="Loft slice spacing (mesh).")
    section_points: int = Field(128, ge=48, le=512, description="Points per passage cross-section (mesh).")

    @model_validator(mode="after")
    def _order(self):
        mm = 1e-3
        checks = [
            (
                self.valve_x > self.vestibule_depth - 1 * mm,
                "valve_x: must be at least vestibule_depth - 1 mm",
            ),
            (
                self.inferior_turbinate_start > self.valve_x + 1 * mm,
                "inferior_turbinate_start: must be > valve_x + 1 mm",
            ),
            (
                self.inferior_turbinate_end > self.inferior_turbinate_start + 10 * mm,
                "inferior_turbinate_end: must be > inferior_turbinate_start + 10 mm",
            ),
            (
                self.middle_turbinate_end > self.middle_turbinate_start + 10 * mm,
                "middle_turbinate_end: must be > middle_turbinate_start + 10 mm",
            ),
            (
                self.superior_turbinate_end > self.superior_turbinate_start + 6 * mm,
                "superior_turbinate_end: must be > superior_turbinate_start + 6 mm",
            ),
            (
                self.choana_x
                > max(self.inferior_turbinate_end, self.middle_turbinate_end, self.superior_turbinate_end)
                + 1 * mm,
                "choana_x: must lie behind the turbinates (> their ends + 1 mm)",
            ),
            (self.posterior_wall_x > self.choana_x + 12 * mm, "posterior_wall_x: must be > choana_x + 12 mm"),
            (
                self.middle_turbinate_floor_gap > self.inferior_turbinate_floor_gap + 8 * mm,
                "middle_turbinate_floor_gap: must be > inferior_turbinate_floor_gap + 8 mm",
            ),
            (
                self.cavity_height > self.middle_turbinate_floor_gap + 14 * mm,
                "cavity_height: must be > middle_turbinate_floor_gap + 14 mm",
            ),
            (
                self.nasopharynx_width > 2 * self.choana_width + self.septum_thickness,
                "nasopharynx_width: must exceed both choanae and the septum",
            ),
            (
                self.nasopharynx_height > self.choana_height + 2 * mm,
                "nasopharynx_height: must be > choana_height + 2 mm",
            ),
            (
                self.septal_deviation_x < self.choana_x - 5 * mm,
                "septal_deviation_x: must be in front of the choana",
            ),
            (
                all(3 * mm <= s <= 12 * mm for s in self.target_semi_axes),
                "target_semi_axes: each must be in [3 mm, 12 mm]",
            ),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        return self


@dataclass(frozen=True)
class Phantom:
    """A generated phantom: airway surface (clinical frame, m), its metadata (JSON-ready) and the
    binary STL of the surface (what ``meshes/phantom.stl`` holds; ``metadata['mesh_sha256']`` is its
    hash)."""

    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    metadata: dict
    stl: bytes

    def write(self, folder, stem: str = "phantom") -> None:
        """Write ``stem.stl`` and ``stem.json`` into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{stem}.stl").write_bytes(self.stl)
        (folder / f"{stem}.json").write_text(metadata_json(self.metadata))


def metadata_json(meta: dict) -> str:
    """The canonical text of a metadata file (sorted keys, 2-space indent, final newline)."""
    return json.dumps(meta, indent=2, sort_keys=True) + "\n"


# ----------------------------------------------------------------------------------------------
# CPU-independent elementary functions
#
# numpy dispatches float64 ``power``, ``exp``, ``log`` and ``arctan2`` to SIMD (SVML) loops on CPUs with
# AVX-512, which differ from the C library's results in the last bit for about 5 % of the arguments
# (measured with numpy 2.4.6: ``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"`` gives the
# libm values). The generator's output must not depend on the CPU it runs on, so these go through the
# C library (``math``), element by element; numpy's exact special cases (square, square root) are kept.
# This is what numpy itself computes on a CPU without AVX-512, so the shipped files are unchanged.

_libm_pow = np.frompyfunc(math.pow, 2, 1)
_libm_exp = np.frompyfunc(math.exp, 1, 1)


def _pow(a, e: float) -> np.ndarray:
    """``a ** e`` for a >= 0 (array or scalar) and a scalar exponent, as the C library gives it."""
    e = float(e)
    a = np.asarray(a, dtype=float)
    if e in (0.0, 0.5, 1.0, 2.0, -1.0):  # numpy's exact fast paths: the same on every CPU
        return a**e
    return np.asarray(_libm_pow(a, e), dtype=float)


def _exp(a) -> np.ndarray:
    return np.asarray(_libm_exp(np.asarray(a, dtype=float)), dtype=float)


# ----------------------------------------------------------------------------------------------
# cross-sections


def _smoothstep(x, a, b):
    t = np.clip((np.asarray(x, float) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


_KNOTS = np.linspace(-1.0, 1.0, 9)  # normalised height of the width profile (bottom .. top)


class _Passage:
    """Keyframed cross-section parameters of the modelled-side passage (metres, clinical frame).

    A section at depth x is ``{(y, z): zb <= z <= zt, lo(z) <= y <= hi(z)}`` with
    ``s = 2 (z - zb)/(zt - zb) - 1``, ``g = (1 - |s|^n)^(1/n)`` and, with the medial wall at
    ``ym + d`` (d: septal deviation) and the width profile ``W(s)`` from the septum,
    ``lo = ym + d + (W - d)(1 - g)/2``, ``hi = ym + d + (W - d)(1 + g)/2``.
    """

    def __init__(self, p: PhantomParams):
        self.p = p
        mm = MM
        zf = self.z_floor
        ys = self.y_septum
        nw, nh = p.nostril_width, p.nostril_height
        vw, fw = p.valve_width, p.floor_width
        cw = p.choana_width
        H = p.cavity_height
        valve_prof = vw * np.array([1.0, 0.9, 0.8, 0.68, 0.55, 0.43, 0.32, 0.22, 0.15])
        cav_prof = fw * np.array([1.0, 1.12, 1.08, 0.96, 0.96, 0.88, 0.68, 0.42, 0.2])
        ch_prof = cw * np.ones(9)
        xv = p.valve_x
        xc = p.choana_x
        xe = xc + 0.6 * (p.posterior_wall_x - xc)  # passage end, inside the nasopharynx
        vest_mid = 0.5 * p.vestibule_depth
        # keyframes: x, z_bottom, z_top, medial wall y, width profile, squareness exponent
        mid_top = zf + H
        kf = [
            (0.0, -nh / 2, nh / 2, -nw / 2, nw * np.ones(9), 2.0),
            (
                vest_mid,
                zf + 0.3 * mm,
                0.5 * (nh / 2 + zf + p.valve_height) + 3.5 * mm,
                0.5 * (-nw / 2 + ys),
                np.array([1.0, 1.1, 1.12, 1.08, 1.0, 0.9, 0.75, 0.55, 0.3]) * max(nw, vw) * 1.05,
                2.6,
            ),
            (xv, zf, zf + p.valve_height, ys, valve_prof, 3.0),
            (0.5 * (xv + p.inferior_turbinate_start) + 4 * mm, zf, zf + 0.85 * H, ys, cav_prof, 6.0),
            (p.inferior_turbinate_start + 12 * mm, zf, mid_top, ys, cav_prof, 8.0),
            (xc - 14 * mm, zf, mid_top - 2 * mm, ys, cav_prof, 8.0),
            (xc - 7 * mm, zf, zf + 0.5 * (H + p.choana_height), ys, 0.5 * (cav_prof + ch_prof), 6.0),
            (xc - 2 * mm, zf, zf + p.choana_height, ys, ch_prof, 4.0),
            (xe, zf, zf + p.choana_height, ys, ch_prof, 4.0),
        ]
        xs = np.array([k[0] for k in kf])
        if np.any(np.diff(xs) <= 0):
            raise ValueError("phantom: keyframes out of order (check valve_x, turbinate and choana depths)")
        self.x_end = xe
        self._zb = PchipInterpolator(xs, [k[1] for k in kf])
        self._zt = PchipInterpolator(xs, [k[2] for k in kf])
        self._ym = PchipInterpolator(xs, [k[3] for k in kf])
        self._w = PchipInterpolator(xs, np.stack([k[4] for k in kf]), axis=0)
        self._n = PchipInterpolator(xs, [k[5] for k in kf])

    # frame constants
    @property
    def z_floor(self) -> float:
        return -0.45 * self.p.nostril_height

    @property
    def y_midline(self) -> float:
        return -0.5 * self.p.nostril_width - 0.5 * self.p.columella_width

    @property
    def y_septum(self) -> float:
        """Undeviated septal surface of the modelled side."""
        return self.y_midline + 0.5 * self.p.septum_thickness

    def deviation(self, x, z):
        """Medial-wall displacement toward the modelled side (m) at depth x, height z."""
        p = self.p
        if p.septal_deviation == 0.0:
            return np.zeros(np.broadcast(x, z).shape)
        r2 = (np.asarray(x) - p.septal_deviation_x) ** 2 + (
            np.asarray(z) - (self.z_floor + p.septal_deviation_z)
        ) ** 2
        return (
            p.septal_deviation
            * _exp(-r2 / (2 * p.septal_deviation_spread**2))
            * _smoothstep(x, 3 * MM, 9 * MM)
        )

    def section(self, x: float, sign: float, levels: int = 400) -> np.ndarray:
        """Dense closed polygon (K, 2) of (y, z) of the passage at depth x.

        sign = +1: the modelled side; -1: the other side (mirrored about the midline). Order: bottom
        point, up the medial wall, top point, down the lateral wall."""
        zb, zt, ym = float(self._zb(x)), float(self._zt(x)), float(self._ym(x))
        widths, n = self._w(x), float(self._n(x))
        s = -np.cos(np.linspace(0.0, np.pi, levels))
        z = zb + 0.5 * (s + 1.0) * (zt - zb)
        g = _pow(np.clip(1.0 - _pow(np.abs(s), n), 0.0, 1.0), 1.0 / n)
        w = np.interp(s, _KNOTS, widths)
        d = sign * self.deviation(x, z)
        d = np.minimum(d, w - 0.4 * MM)  # a deviation never inverts the passage
        lo = ym + d + (w - d) * (1 - g) / 2
        hi = ym + d + (w - d) * (1 + g) / 2
        y = np.concatenate([lo, hi[-2:0:-1]])
        zz = np.concatenate([z, z[-2:0:-1]])
        if sign < 0:
            y = 2 * self.y_midline - y
        return np.stack([y, zz], axis=1)

    def nominal_area(self, x: float) -> float:
        poly = self.section(x, +1.0, levels=4000)
        a, _, _ = meshops.polygon_area_moments(poly)
        return abs(a)


def _resample_closed(poly: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length along a closed polygon, starting at its first point."""
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, t[-1], n, endpoint=False)
    return np.stack([np.interp(u, t, closed[:, 0]), np.interp(u, t, closed[:, 1])], axis=1)


def _passage_mesh(pa: _Passage, sign: float) -> tuple[np.ndarray, np.ndarray]:
    p = pa.p
    fine_end = p.valve_x + 4 * MM
    xs_fine = np.arange(0.0, fine_end, 0.5 * min(p.slice_spacing, 1 * MM))
    xs_rest = np.arange(fine_end, pa.x_end, p.slice_spacing)
    xs = np.concatenate([xs_fine, xs_rest, [pa.x_end]])
    rings = []
    for x in xs:
        yz = _resample_closed(pa.section(x, sign), p.section_points)
        rings.append(np.column_stack([np.full(len(yz), x), yz]))
    return meshops.loft(rings)


# ----------------------------------------------------------------------------------------------
# turbinates and nasopharynx


@dataclass(frozen=True)
class _Turbinate:
    name: str
    x0: float
    x1: float
    gap: float  # medial extreme, from the undeviated septum
    floor_gap: float  # lower extreme, above the floor
    a: float  # semi-axis across the lateral direction (before the tilt)
    b: float  # semi-axis along the vertical direction (before the tilt)
    tilt_deg: float  # top toward lateral


def _turbinates(p: PhantomParams) -> list[_Turbinate]:
    mm = MM
    st_floor = p.middle_turbinate_floor_gap + 11.5 * mm
    return [
        _Turbinate(
            "inferior",
            p.inferior_turbinate_start,
            p.inferior_turbinate_end,
            p.common_meatus_gap,
            p.inferior_turbinate_floor_gap,
            5.5 * mm,
            7.0 * mm,
            30.0,
        ),
        _Turbinate(
            "middle",
            p.middle_turbinate_start,
            p.middle_turbinate_end,
            p.common_meatus_gap,
            p.middle_turbinate_floor_gap,
            4.5 * mm,
            6.0 * mm,
            25.0,
        ),
        _Turbinate(
            "superior",
            p.superior_turbinate_start,
            p.superior_turbinate_end,
            p.common_meatus_gap - 0.5 * mm,
            st_floor,
            3.2 * mm,
            3.5 * mm,
            20.0,
        ),
    ]


def _turbinate_placement(t: _Turbinate, swelling: float):
    """Centre (m from septum, h above floor), rotated axes and swollen semi-axes of the section."""
    al = np.deg2rad(t.tilt_deg)
    u = np.array([np.cos(al), -np.sin(al)])  # semi-axis a (lateral, tilted down)
    v = np.array([np.sin(al), np.cos(al)])  # semi-axis b (vertical, top toward lateral)
    ext_m = np.hypot(t.a * u[0], t.b * v[0])
    ext_h = np.hypot(t.a * u[1], t.b * v[1])
    centre = np.array([t.gap + ext_m, t.floor_gap + ext_h])  # placed before swelling
    return centre, u, v, t.a + swelling, t.b + swelling


def _turbinate_mesh(
    pa: _Passage, t: _Turbinate, sign: float, swelling: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed solid: tilted elliptic sections along x, tapering (about the lateral root) to poles."""
    p = pa.p
    centre, u, v, a, b = _turbinate_placement(t, swelling)
    th = math.atan2(float(b * v[0]), float(a * u[0]))  # the section's lateral-most point
    root = centre + 0.85 * (a * np.cos(th) * u + b * np.sin(th) * v)  # just inside it: buried in the wall
    x0, x1 = t.x0 - swelling, t.x1 + swelling
    k = 48
    ang = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    ring2d = centre + np.outer(a * np.cos(ang), u) + np.outer(b * np.sin(ang), v)  # (k, 2) (m, h)
    nr = max(int(np.ceil((x1 - x0) / p.slice_spacing)), 8)
    uu = np.linspace(-1.0, 1.0, nr + 1)
    rings = []
    for i, q in enumerate(uu):
        x = x0 + 0.5 * (q + 1.0) * (x1 - x0)
        if i == 0 or i == nr:
            pts = root[None, :]
        else:
            f = math.pow(1.0 - math.pow(abs(float(q)), 2.5), 1.0 / 2.5)
            pts = root + f * (ring2d - root)
        m, h = pts[:, 0], pts[:, 1]
        y = pa.y_septum + m
        if sign < 0:
            y = 2 * pa.y_midline - y
        rings.append(np.column_stack([np.full(len(m), x), y, pa.z_floor + h]))
    return meshops.loft(rings, cap_start=False, cap_end=False)


def _superellipsoid(center, semi, power: float, subdivisions: int = 5) -> tuple[np.ndarray, np.ndarray]:
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    d = np.asarray(ico.vertices, dtype=float)
    semi = np.asarray(semi, float)
    r = 1.0 / _pow(_pow(np.abs(d / semi), power).sum(axis=1), 1.0 / power)
    v = np.asarray(center, float) + d * r[:, None]
    f = np.asarray(ico.faces, dtype=np.int64)
    if meshops.signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


_NP_POWER = 8.0


def _nasopharynx(pa: _Passage):
    p = pa.p
    x_front = p.choana_x - 1 * MM
    ax = 0.5 * (p.posterior_wall_x - x_front)
    xc = x_front + ax
    az = 0.5 * p.nasopharynx_height
    zc = pa.z_floor - 3 * MM + az
    ay = 0.5 * p.nasopharynx_width
    return (xc, pa.y_midline, zc), (ax, ay, az)


def _np_surface_x(pa: _Passage, y, z) -> np.ndarray:
    """x of the posterior nasopharyngeal wall at (y, z) (the superellipsoid's back face)."""
    (xc, yc, zc), (ax, ay, az) = _nasopharynx(pa)
    q = _pow(np.abs((np.asarray(y) - yc) / ay), _NP_POWER)
    q = q + _pow(np.abs((np.asarray(z) - zc) / az), _NP_POWER)
    return xc + ax * _pow(np.clip(1.0 - q, 0.0, None), 1.0 / _NP_POWER)


# ----------------------------------------------------------------------------------------------
# assembly


def _ellipse_dict(center, normal, axes, semi) -> dict:
    return {
        "center": [float(c) for c in center],
        "normal": [float(c) for c in normal],
        "axes": [[float(c) for c in a] for a in axes],
        "semi_axes": [float(s) for s in semi],
    }


def generate_phantom(params: PhantomParams | dict | None = None, name: str = "phantom") -> Phantom:
    """Build the phantom airway and its metadata, deterministically from ``params``."""
    if params is None:
        params = PhantomParams()
    elif isinstance(params, dict):
        params = PhantomParams(**params)
    p = params
    pa = _Passage(p)
    sw = p.turbinate_swelling

    parts = []
    cutters = []
    for sign in (+1.0, -1.0):
        parts.append(meshops.to_manifold(*_passage_mesh(pa, sign)))
        for t in _turbinates(p):
            cutters.append(meshops.to_manifold(*_turbinate_mesh(pa, t, sign, sw)))
    c, semi = _nasopharynx(pa)
    nasoph = meshops.to_manifold(*_superellipsoid(c, semi, _NP_POWER))
    passages = meshops.boolean(parts[0], [parts[1]], "add")
    passages = meshops.boolean(passages, cutters, "subtract")
    airway = meshops.boolean(passages, [nasoph], "add")
    pieces = airway.decompose()
    if len(pieces) > 1:  # tiny pockets cut off by swollen turbinates: keep the airway proper
        pieces = sorted(pieces, key=lambda m: -m.volume())
        airway = pieces[0]
    v, f = meshops.from_manifold(airway)

    # landmarks in the right-side construction, then scaled / mirrored together with the mesh
    nh, nw = p.nostril_height, p.nostril_width
    nostril = _ellipse_dict([0, 0, 0], [1, 0, 0], [[0, 0, 1], [0, 1, 0]], [nh / 2, nw / 2])
    ty = 0.0
    tz = 0.0
    tx = float(_np_surface_x(pa, ty, tz))
    target = _ellipse_dict([tx, ty, tz], [-1, 0, 0], [[0, 0, 1], [0, 1, 0]], p.target_semi_axes)
    x_mid_cavity = 0.5 * (p.inferior_turbinate_start + p.inferior_turbinate_end)
    meta = {
        "palate_plane": {
            "point": [x_mid_cavity, pa.y_septum + 0.5 * p.floor_width, pa.z_floor],
            "normal": [0, 0, 1],
        },
        "septum_plane": {
            "point": [x_mid_cavity, pa.y_midline, pa.z_floor + 0.5 * p.cavity_height],
            "normal": [0, 1, 0],
        },
        "columella": [0.0, -nw / 2, 0.0],
        "ala": [0.0, nw / 2, 0.0],
    }
    dims = _dimensions(pa)

    # scale about the nostril centre, then mirror for the left side
    s = p.scale
    v = v * s
    mirror = p.side == "left"
    if mirror:
        v[:, 1] *= -1
        f = f[:, ::-1].copy()

    def pt(q):
        q = np.asarray(q, float) * s
        if mirror:
            q[1] *= -1
        return q.tolist()

    def vec(q):
        q = np.asarray(q, float)
        if mirror:
            q = q * np.array([1, -1, 1])
        return q.tolist()

    def ell(e):
        return {
            "center": pt(e["center"]),
            "normal": vec(e["normal"]),
            "axes": [vec(a) for a in e["axes"]],
            "semi_axes": [x * s for x in e["semi_axes"]],
        }

    v, f = _float32_exact(v, f)
    stl = meshops.stl_bytes(v, f, header=f"swabsim phantom v{GENERATOR_VERSION}")
    metadata = {
        "name": name,
        "units": "m",
        "kind": "phantom",
        "provenance": f"swabsim parametric phantom (generator v{GENERATOR_VERSION})",
        "side": p.side,
        "medial_direction": [0.0, 1.0 if mirror else -1.0, 0.0],
        "frame": "clinical: origin nostril centre, +x posterior parallel to the palate, +z superior, "
        "+y patient right (y = z cross x)",
        "nostril": ell(nostril),
        "target": ell(target),
        "palate_plane": {"point": pt(meta["palate_plane"]["point"]), "normal": [0.0, 0.0, 1.0]},
        "septum_plane": {
            "point": pt(meta["septum_plane"]["point"]),
            "normal": vec(meta["septum_plane"]["normal"]),
        },
        "columella": pt(meta["columella"]),
        "ala": pt(meta["ala"]),
        "other_nostril": ell(_other_nostril(pa)),
        "reached": {"rule": "tip within tolerance_m of the target patch", "tolerance_m": 0.002},
        "dimensions": {
            k: float(val) * s if k.endswith("_m") else (float(val) * s * s if k.endswith("_m2") else val)
            for k, val in dims.items()
        },
        "params": p.model_dump(mode="json"),
        "outlets": [],
        "tissue": {"options": TissueOptions().key()},
        "grid": {"voxel_m": 0.5e-3},
        "mesh_sha256": hashlib.sha256(stl).hexdigest(),
    }
    return Phantom(v, f, metadata, stl)


# The phantoms shipped in ``meshes/`` (``<name>.stl`` + ``<name>.json``): name -> the parameters that
# differ from the defaults, and why. ``generate_shipped(name)`` regenerates them byte for byte.
SHIPPED_VARIANTS: dict[str, tuple[dict, str]] = {
    "phantom": ({}, ""),
    "phantom_narrow": (
        {"inferior_turbinate_floor_gap": 1 * MM},
        "inferior turbinate 1 mm above the floor (congested): the floor route is the channel between "
        "it and the septum, and no straight line from the nostril to the target clears a 1 mm swab",
    ),
}


def generate_shipped(name: str) -> Phantom:
    """The shipped phantom ``name`` (a key of :data:`SHIPPED_VARIANTS`), as in ``meshes/``."""
    if name not in SHIPPED_VARIANTS:
        raise ValueError(f"name: {name!r} is not a shipped phantom ({', '.join(SHIPPED_VARIANTS)})")
    changes, why = SHIPPED_VARIANTS[name]
    ph = generate_phantom(PhantomParams(**changes), name=name)
    if changes:
        meta = dict(ph.metadata)
        meta["provenance"] = (
            f"{meta['provenance']}, variant {name}: {json.dumps(changes, sort_keys=True)} ({why})"
        )
        ph = Phantom(ph.vertices, ph.faces, meta, ph.stl)
    return ph


def _float32_exact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Round the vertices to float32 (what STL stores), so that the written file reads back as the same
    mesh; merges vertices that become equal and drops faces that collapse, then canonicalises."""
    v32 = v.astype(np.float32)
    uniq, inv = np.unique(v32, axis=0, return_inverse=True)
    f = inv.ravel()[f]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    v, f = meshops.canonical(uniq.astype(np.float64), f[ok])
    meshops.to_manifold(v, f)  # still a closed 2-manifold (raises otherwise)
    return v, f


def _other_nostril(pa: _Passage) -> dict:
    p = pa.p
    cy = 2 * pa.y_midline
    return _ellipse_dict(
        [0, cy, 0], [1, 0, 0], [[0, 0, 1], [0, 1, 0]], [p.nostril_height / 2, p.nostril_width / 2]
    )


def _dimensions(pa: _Passage) -> dict:
    """Nominal (design) dimensions, from the construction, before scale: lengths in m, areas in m^2."""
    p = pa.p
    xs = np.linspace(p.vestibule_depth - 3 * MM, p.valve_x + 5 * MM, 41)
    areas = np.array([pa.nominal_area(x) for x in xs])
    i = int(np.argmin(areas))
    return {
        "nostril_to_posterior_wall_m": float(_np_surface_x(pa, 0.0, 0.0)),
        "valve_x_m": float(xs[i]),
        "valve_area_m2": float(areas[i]),
        "floor_z_m": pa.z_floor,
        "septum_y_m": pa.y_septum,
        "midline_y_m": pa.y_midline,
        "cavity_height_m": p.cavity_height,
        "floor_width_m": p.floor_width,
        "common_meatus_gap_m": p.common_meatus_gap - p.turbinate_swelling,
        "inferior_turbinate_lower_edge_m": p.inferior_turbinate_floor_gap - p.turbinate_swelling,
        "inferior_turbinate_start_m": p.inferior_turbinate_start - p.turbinate_swelling,
        "inferior_turbinate_end_m": p.inferior_turbinate_end + p.turbinate_swelling,
        "choana_x_m": p.choana_x,
        "choana_height_m": p.choana_height,
        "choana_width_m": p.choana_width,
    }
