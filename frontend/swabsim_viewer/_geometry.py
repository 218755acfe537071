"""Pure array functions of the viewer: drawing ellipses and planes, colouring the swab, projecting
points to the screen. No physics and no anatomy package: the inputs are the anatomy metadata that
the API serves (``GET /anatomies/{name}``) and the playback trace (``GET /jobs/{id}/result/trace``).

Frames: the anatomy frame of the API (metres); the scene draws it in millimetres (``MM``) so the
grid and the axes read in mm.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MM",
    "SHAFT_RADIUS_M",
    "bending_strain",
    "camera_pose",
    "clearance_colour",
    "colormap",
    "curvature",
    "decimate",
    "ellipse_disk",
    "ellipse_outline",
    "ellipse_radius",
    "from_scene",
    "plane_quad",
    "polyline_segments",
    "project_to_screen",
    "to_scene",
]

MM = 1e3
"""Scene units per metre: the scene is drawn in millimetres."""

SHAFT_RADIUS_M = 1e-3
"""Swab shaft radius r, m (the engine's default ``Beam.radius``): surface bending strain = kappa * r."""


def to_scene(points_m) -> np.ndarray:
    """Metres (..., 3) -> scene millimetres (..., 3), float32."""
    return (np.asarray(points_m, dtype=float) * MM).astype(np.float32)


def from_scene(points_mm) -> np.ndarray:
    """Scene millimetres (..., 3) -> metres (..., 3), float64."""
    return np.asarray(points_mm, dtype=float) / MM


def _ellipse_frame(ellipse: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    c = np.asarray(ellipse["center"], float)
    a1, a2 = (np.asarray(a, float) for a in ellipse["axes"])
    r1, r2 = (float(r) for r in ellipse["semi_axes"])
    return c, a1 * r1, a2 * r2, np.asarray(ellipse["normal"], float)


def ellipse_outline(ellipse: dict, n: int = 64) -> np.ndarray:
    """Points (n, 3) m on the rim of an ellipse given as the API's metadata dict (``center``,
    ``axes`` (2, 3), ``semi_axes`` (2,) m)."""
    c, u, v, _ = _ellipse_frame(ellipse)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return c + np.cos(t)[:, None] * u + np.sin(t)[:, None] * v


def ellipse_disk(ellipse: dict, n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A fan triangulation of the ellipse's disk: vertices (n + 1, 3) m (centre first), faces (n, 3)."""
    rim = ellipse_outline(ellipse, n)
    vertices = np.vstack([np.asarray(ellipse["center"], float)[None], rim])
    i = np.arange(n)
    faces = np.stack([np.zeros(n, int), 1 + i, 1 + (i + 1) % n], axis=1)
    return vertices, faces


def ellipse_radius(ellipse: dict, point) -> float:
    """In-disk radius of ``point`` (3,) m after projection on the ellipse's plane: <= 1 inside."""
    c, u, v, _ = _ellipse_frame(ellipse)
    d = np.asarray(point, float) - c
    return float(np.hypot(d @ u / (u @ u), d @ v / (v @ v)))


def plane_quad(point, normal, center, half_size: float) -> tuple[np.ndarray, np.ndarray]:
    """A square patch of the plane (``point``, ``normal``) centred on the projection of ``center``:
    vertices (4, 3), faces (2, 3). Units follow the inputs."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    p0 = np.asarray(point, float)
    c = np.asarray(center, float)
    c = c - ((c - p0) @ n) * n
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    h = float(half_size)
    vertices = np.array([c - h * e1 - h * e2, c + h * e1 - h * e2, c + h * e1 + h * e2, c - h * e1 + h * e2])
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def polyline_segments(points) -> np.ndarray:
    """Consecutive pairs of a polyline (N, 3) -> segments (N - 1, 2, 3), for ``add_line_segments``."""
    p = np.asarray(points)
    return np.stack([p[:-1], p[1:]], axis=1)


def curvature(nodes) -> np.ndarray:
    """Discrete curvature (..., N) 1/m of polylines (..., N, 3) m: the turning angle at each interior
    node over the mean length of its two segments; the end nodes copy their neighbours."""
    x = np.asarray(nodes, float)
    e = np.diff(x, axis=-2)
    length = np.linalg.norm(e, axis=-1)
    t = e / np.maximum(length, 1e-15)[..., None]
    cos = np.clip(np.sum(t[..., 1:, :] * t[..., :-1, :], axis=-1), -1.0, 1.0)
    k_inner = np.arccos(cos) / np.maximum(0.5 * (length[..., 1:] + length[..., :-1]), 1e-15)
    return np.concatenate([k_inner[..., :1], k_inner, k_inner[..., -1:]], axis=-1)


def bending_strain(nodes, radius: float = SHAFT_RADIUS_M) -> np.ndarray:
    """Surface bending strain (..., N), dimensionless: curvature times the shaft radius."""
    return curvature(nodes) * radius


_RAMP = np.array(
    [
        [49, 54, 149],
        [69, 117, 180],
        [116, 173, 209],
        [171, 217, 233],
        [254, 224, 144],
        [253, 174, 97],
        [244, 109, 67],
        [215, 48, 39],
    ],
    dtype=float,
)


def colormap(values, vmax: float, vmin: float = 0.0) -> np.ndarray:
    """RGB uint8 (..., 3) of ``values`` (...) on a blue-to-red ramp between ``vmin`` and ``vmax``."""
    v = np.asarray(values, float)
    span = max(float(vmax) - float(vmin), 1e-30)
    s = np.clip((v - vmin) / span, 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(s.astype(int), len(_RAMP) - 2)
    f = (s - i)[..., None]
    return np.round(_RAMP[i] * (1.0 - f) + _RAMP[i + 1] * f).astype(np.uint8)


CLEAR_GREEN = (46, 160, 67)
CLEAR_AMBER = (230, 160, 0)
CLEAR_RED = (214, 40, 40)


def clearance_colour(clearance_m: float | None, margin_m: float = 0.5e-3) -> tuple[int, int, int]:
    """Colour code of a rigid-line clearance: green at least ``margin_m`` free, amber between 0 and
    the margin, red through tissue; grey when unknown."""
    if clearance_m is None or not np.isfinite(clearance_m):
        return (150, 150, 150)
    if clearance_m >= margin_m:
        return CLEAR_GREEN
    if clearance_m >= 0.0:
        return CLEAR_AMBER
    return CLEAR_RED


def _quat_to_matrix(wxyz) -> np.ndarray:
    w, x, y, z = (float(q) for q in wxyz)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def project_to_screen(points, wxyz, position, fov: float, width: float, height: float) -> np.ndarray:
    """Pixel coordinates (N, 2) of scene points (N, 3) seen by a viser camera.

    ``wxyz``/``position``: the camera-to-world pose in viser's OpenCV convention (+z forward, +y
    down); ``fov``: vertical field of view, rad; ``width`` x ``height``: the canvas in pixels."""
    r = _quat_to_matrix(wxyz)
    p = (np.atleast_2d(np.asarray(points, float)) - np.asarray(position, float)) @ r
    f = 0.5 * height / np.tan(0.5 * fov)
    return np.stack([width / 2 + f * p[:, 0] / p[:, 2], height / 2 + f * p[:, 1] / p[:, 2]], axis=1)


def camera_pose(metadata: dict, distance_factor: float = 1.45) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A default camera (position, look_at, up) in scene mm for an anatomy: looking at the middle of
    the nostril-target line from anterior, lateral and above, so that both ellipses face the camera
    obliquely (a click can land inside either)."""
    s = np.asarray(metadata["nostril"]["center"], float)
    e = np.asarray(metadata["target"]["center"], float)
    axis = e - s
    length = float(np.linalg.norm(axis)) or 0.05
    axis = axis / length
    up = np.asarray(metadata.get("palate_plane", {}).get("normal", (0.0, 0.0, 1.0)), float)
    up = up - (up @ axis) * axis
    if np.linalg.norm(up) < 1e-9:
        up = np.array([0.0, 0.0, 1.0])
    up /= np.linalg.norm(up)
    side = np.cross(up, axis)  # +y (patient right) for the clinical frame
    look = 0.5 * (s + e)
    direction = -1.2 * axis + 0.9 * side + 0.6 * up
    direction /= np.linalg.norm(direction)
    position = look + direction * length * distance_factor
    return position * MM, look * MM, up


def decimate(
    vertices, faces, max_faces: int = 30_000, cell: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A lighter copy of a triangle mesh for display, by vertex clustering: vertices (V, 3) are merged
    per cubic cell (the mean of each cell), and faces (F, 3) that collapse are dropped. The cell
    starts at 1/400 of the mesh's size (or ``cell``) and grows until at most ``max_faces`` remain.
    Returns (vertices (V', 3), faces (F', 3)); meshes already small enough come back unchanged."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if len(f) <= max_faces:
        return v, f
    lo = v.min(axis=0)
    size = float(np.max(v.max(axis=0) - lo)) or 1.0
    h = cell or size / 400.0
    for _ in range(40):
        keys = np.floor((v - lo) / h).astype(np.int64)
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        nv = np.zeros((len(counts), 3))
        np.add.at(nv, inverse, v)
        nv /= counts[:, None]
        nf = inverse[f]
        ok = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
        nf = nf[ok]
        _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
        nf = nf[np.sort(first)]
        if len(nf) <= max_faces:
            return nv, nf
        h *= 1.25
    return nv, nf
