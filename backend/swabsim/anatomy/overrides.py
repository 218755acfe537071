"""Landmark overrides of the import pipeline (``--landmarks``: a dict, JSON text or a JSON file): read,
checked key by key (the message names the key and what it expects) and scaled to metres; an ellipse's
in-plane axes completed; landmarks moved into the clinical frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import landmarks as lm
from .readers import ImportRefused

__all__ = ["complete_axes", "load_overrides", "parse_overrides", "to_frame"]


def _vec(x, where: str) -> np.ndarray:
    if not (isinstance(x, (list, tuple)) and len(x) == 3 and all(isinstance(c, (int, float)) for c in x)):
        raise ImportRefused(f"landmarks.{where}: expected three numbers [x, y, z]")
    a = np.asarray(x, dtype=float)
    if not np.isfinite(a).all():
        raise ImportRefused(f"landmarks.{where}: must be finite")
    return a


def load_overrides(marks) -> dict | None:
    """Landmark overrides as given (a dict, JSON text or a JSON file path) -> a dict, unchecked."""
    if marks is None:
        return None
    if isinstance(marks, (str, Path)):
        text = str(marks)
        p = Path(text)
        if not text.lstrip().startswith("{") and p.is_file():
            text = p.read_text()
        try:
            marks = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ImportRefused(f"landmarks: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(marks, dict):
        raise ImportRefused("landmarks: must be a JSON object")
    return marks


def parse_overrides(marks, factor: float) -> dict:
    """Landmark overrides in the file's coordinates and units -> metres (same frame)."""
    marks = load_overrides(marks)
    if not marks:
        return {}
    unknown = set(marks) - set(lm.OVERRIDABLE)
    if unknown:
        raise ImportRefused(
            f"landmarks: unknown key(s) {sorted(unknown)}; allowed: {', '.join(lm.OVERRIDABLE)}"
        )
    out: dict = {}
    for key, val in marks.items():
        if key in ("columella", "ala"):
            out[key] = (_vec(val, key) * factor).tolist()
        elif key in ("palate_plane", "septum_plane"):
            if not isinstance(val, dict) or set(val) != {"point", "normal"}:
                raise ImportRefused(f'landmarks.{key}: expected {{"point": [x, y, z], "normal": [x, y, z]}}')
            n = _vec(val["normal"], f"{key}.normal")
            if np.linalg.norm(n) == 0:
                raise ImportRefused(f"landmarks.{key}.normal: must be non-zero")
            out[key] = {
                "point": (_vec(val["point"], f"{key}.point") * factor).tolist(),
                "normal": (n / np.linalg.norm(n)).tolist(),
            }
        else:
            if not isinstance(val, dict) or not {"center", "normal", "semi_axes"} <= set(val):
                raise ImportRefused(
                    f'landmarks.{key}: expected an ellipse {{"center", "normal", "semi_axes" [, "axes"]}}}}'
                )
            sa = val["semi_axes"]
            if not (
                isinstance(sa, (list, tuple))
                and len(sa) == 2
                and all(isinstance(x, (int, float)) and x > 0 for x in sa)
            ):
                raise ImportRefused(f"landmarks.{key}.semi_axes: expected two positive numbers")
            n = _vec(val["normal"], f"{key}.normal")
            if np.linalg.norm(n) == 0:
                raise ImportRefused(f"landmarks.{key}.normal: must be non-zero")
            n = n / np.linalg.norm(n)
            e = {
                "center": (_vec(val["center"], f"{key}.center") * factor).tolist(),
                "normal": n.tolist(),
                "semi_axes": [float(x) * factor for x in sa],
                "source": "landmarks file",
            }
            if "axes" in val:
                ax = val["axes"]
                if not (isinstance(ax, (list, tuple)) and len(ax) == 2):
                    raise ImportRefused(f"landmarks.{key}.axes: expected two vectors")
                a0 = _vec(ax[0], f"{key}.axes[0]")
                a0 = a0 - (a0 @ n) * n
                if np.linalg.norm(a0) < 1e-9:
                    raise ImportRefused(f"landmarks.{key}.axes[0]: must not be parallel to the normal")
                a0 /= np.linalg.norm(a0)
                a1 = np.cross(n, a0)
                if a1 @ _vec(ax[1], f"{key}.axes[1]") < 0:
                    a1 = -a1
                e["axes"] = [a0.tolist(), a1.tolist()]
            out[key] = e
    return out


def complete_axes(e: dict, up: np.ndarray, right: np.ndarray) -> dict:
    """An ellipse without in-plane ``axes``: its first axis the projection of ``up`` (else normal x
    ``right``), its second toward ``right``."""
    if "axes" in e:
        return e
    n = np.asarray(e["normal"], float)
    a0 = up - (up @ n) * n
    a0 = (
        a0 / np.linalg.norm(a0)
        if np.linalg.norm(a0) > 1e-9
        else np.cross(n, right) / np.linalg.norm(np.cross(n, right))
    )
    a1 = np.cross(n, a0)
    a1 = a1 * (1.0 if a1 @ right >= 0 else -1.0)
    return dict(e, axes=[a0.tolist(), a1.tolist()])


def to_frame(marks: dict, rot: np.ndarray, origin: np.ndarray) -> dict:
    """Landmarks (points, planes, ellipses with axes) moved into the frame ``p' = rot @ (p - origin)``."""

    def pt(p):
        return (rot @ (np.asarray(p, float) - origin)).tolist()

    def vec(d):
        return (rot @ np.asarray(d, float)).tolist()

    out = {}
    for k, val in marks.items():
        if k in ("columella", "ala"):
            out[k] = pt(val)
        elif k in ("palate_plane", "septum_plane"):
            out[k] = {"point": pt(val["point"]), "normal": vec(val["normal"])}
        else:
            e = {
                "center": pt(val["center"]),
                "normal": vec(val["normal"]),
                "axes": [vec(a) for a in val["axes"]],
                "semi_axes": [float(s) for s in val["semi_axes"]],
            }
            for extra in ("source", "area_m2"):
                if extra in val:
                    e[extra] = val[extra]
            out[k] = e
    return out
