"""Insertion lines in clinical terms.

Clinical frame of an anatomy (from its metadata): ``up`` is the palate plane's normal turned superior;
``medial`` is the septum plane's normal turned from the nostril towards the septum, made orthogonal to
``up``; ``posterior = medial x up`` turned towards the target. For a direction d:

    pitch = asin(d . up)                      degrees, negative = down (towards the floor)
    yaw   = atan2(d . medial, d . posterior)  degrees, positive = towards the septum

and d = cos(pitch) (cos(yaw) posterior + sin(yaw) medial) + sin(pitch) up. A line given as start +
pitch + yaw ends where it meets the target ellipse's plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ClinicalFrame", "PathError", "clinical_frame", "describe_path", "resolve_path"]


class PathError(ValueError):
    """A path that does not fit the anatomy; the message starts with the field name."""


@dataclass(frozen=True)
class ClinicalFrame:
    posterior: np.ndarray
    medial: np.ndarray
    up: np.ndarray

    def direction(self, pitch_deg: float, yaw_deg: float) -> np.ndarray:
        p, y = np.deg2rad(pitch_deg), np.deg2rad(yaw_deg)
        return np.cos(p) * (np.cos(y) * self.posterior + np.sin(y) * self.medial) + np.sin(p) * self.up

    def angles(self, direction) -> tuple[float, float]:
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        pitch = np.degrees(np.arcsin(np.clip(d @ self.up, -1.0, 1.0)))
        yaw = np.degrees(np.arctan2(d @ self.medial, d @ self.posterior))
        return float(pitch), float(yaw)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def clinical_frame(anatomy) -> ClinicalFrame:
    meta = anatomy.metadata
    nostril = anatomy.nostril
    target = anatomy.target_ellipse
    c = np.asarray(nostril.center)
    up = _unit(meta["palate_plane"]["normal"])
    # superior: the cavity (target) lies above the floor; fall back to +z of the frame
    if up @ np.array([0.0, 0.0, 1.0]) < 0:
        up = -up
    sp = meta["septum_plane"]
    med = _unit(sp["normal"])
    if med @ (np.asarray(sp["point"]) - c) < 0:
        med = -med
    med = _unit(med - (med @ up) * up)
    post = np.cross(med, up)
    if post @ (np.asarray(target.center) - c) < 0:
        post = -post
    return ClinicalFrame(posterior=post, medial=med, up=up)


def _line_plane(start, direction, plane_point, plane_normal) -> np.ndarray | None:
    denom = direction @ plane_normal
    if abs(denom) < 1e-9:
        return None
    t = ((plane_point - start) @ plane_normal) / denom
    if t <= 0:
        return None
    return start + t * direction


def resolve_path(anatomy, spec, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) in m from a PathSpec-like object (start + end, or start + pitch_deg + yaw_deg).

    With ``check``, the start must lie in the nostril ellipse and the end in the target ellipse
    (to 1e-6 of the in-disk radius, and within 1 mm of each plane); else :class:`PathError`."""
    start = np.asarray(spec.start, float)
    nostril, target = anatomy.nostril, anatomy.target_ellipse
    if spec.end is not None:
        end = np.asarray(spec.end, float)
    else:
        d = clinical_frame(anatomy).direction(spec.pitch_deg, spec.yaw_deg)
        end = _line_plane(start, d, np.asarray(target.center), np.asarray(target.normal))
        if end is None:
            raise PathError("pitch_deg: the line never reaches the target ellipse's plane")
    if check:
        if not nostril.contains(start, tol=1e-6)[0]:
            uv = nostril.coords(start)
            raise PathError(
                f"start: must lie on the nostril ellipse (in-disk radius {np.hypot(*uv):.3f} > 1, "
                f"or more than 1 mm off its plane)"
            )
        if not target.contains(end, tol=1e-6)[0]:
            uv = target.coords(end)
            field = "end" if spec.end is not None else "pitch_deg"
            raise PathError(
                f"{field}: the line must end on the target ellipse (in-disk radius "
                f"{np.hypot(*uv):.3f} > 1, or more than 1 mm off its plane)"
            )
    return start, end


def describe_path(anatomy, start, end) -> dict:
    """Clinical description of a line: pitch, yaw, entry offset from the columella."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    frame = clinical_frame(anatomy)
    pitch, yaw = frame.angles(end - start)
    meta = anatomy.metadata
    col, ala = np.asarray(meta["columella"], float), np.asarray(meta["ala"], float)
    rel = start - col
    span = ala - col
    frac = float(rel @ span / (span @ span)) if span @ span > 0 else float("nan")
    return {
        "start": start.tolist(),
        "end": end.tolist(),
        "pitch_deg": pitch,
        "yaw_deg": yaw,
        "offset_mm": float(np.linalg.norm(rel) * 1e3),
        "offset_fraction_to_ala": frac,
        "length_m": float(np.linalg.norm(end - start)),
    }
