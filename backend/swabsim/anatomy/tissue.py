"""Derive the tissue solid from an airway surface (the paper's section II-B, with manifold3d).

The airway mesh is the air. The tissue is

    (convex hull of the airway, grown by ``margin``) intersected with {x >= 0}
    minus the airway
    minus a prism through each nostril (the nostril ellipse, extruded outward along -normal)
    minus a prism through each open outlet (a field-of-view cut), extruded outward.

Everything outside that solid is air: the lumen, the region in front of the face (x < 0, where the
swab starts), and the space around the head. Growing the hull keeps the tissue at least ``margin``
thick around the airway's outermost parts, so a pushed swab meets tissue rather than slipping out of
the head through a zero-thickness skin.

Input and output are in the clinical frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d
import numpy as np

from . import meshops

__all__ = ["TissueOptions", "derive_tissue", "ellipse_ring"]


@dataclass(frozen=True)
class TissueOptions:
    margin: float = 10e-3  # hull growth, m
    nostril_inset: float = 0.3e-3  # how far inside the nostril plane the nostril prism starts, m
    bore_length: float = 40e-3  # how far outward the prisms reach (past the face), m
    outlet_inset: float = 0.3e-3
    ring_points: int = 96

    def key(self) -> dict:
        return {
            "margin": self.margin,
            "nostril_inset": self.nostril_inset,
            "bore_length": self.bore_length,
            "outlet_inset": self.outlet_inset,
            "ring_points": self.ring_points,
        }


def ellipse_ring(ell: dict, n: int) -> np.ndarray:
    """(n, 3) points on the boundary of an ellipse dict (center, axes, semi_axes)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    c = np.asarray(ell["center"], float)
    a0, a1 = (np.asarray(a, float) for a in ell["axes"])
    s0, s1 = ell["semi_axes"]
    return c + np.outer(s0 * np.cos(t), a0) + np.outer(s1 * np.sin(t), a1)


def _prism(ring: np.ndarray, outward: np.ndarray, inset: float, length: float):
    """Closed prism: ``ring`` moved ``inset`` inward (against ``outward``) to ``length`` outward."""
    outward = np.asarray(outward, float) / np.linalg.norm(outward)
    rings = [ring - inset * outward, ring + length * outward]
    return meshops.to_manifold(*meshops.loft(rings))


def _grown_hull(v: np.ndarray, margin: float):
    import trimesh  # on use: loading swabsim.anatomy stays light (see the package docstring)

    hull = manifold3d.Manifold.hull_points(np.ascontiguousarray(v, dtype=np.float64))
    hv, _ = meshops.from_manifold(hull)
    dirs = np.asarray(trimesh.creation.icosphere(subdivisions=2).vertices, float)
    pts = (hv[:, None, :] + margin * dirs[None, :, :]).reshape(-1, 3)
    return manifold3d.Manifold.hull_points(np.ascontiguousarray(pts))


def derive_tissue(
    airway_v: np.ndarray,
    airway_f: np.ndarray,
    nostrils: list[dict],
    outlets: list[dict] | None = None,
    options: TissueOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Tissue surface (V, 3), (F, 3) and a report dict.

    ``nostrils``: ellipse dicts whose ``normal`` points into the head (the insertion direction).
    ``outlets``: dicts {"ring": (K, 3) points, "outward": (3,)} for open cuts to keep open to the
    outside. Raises ValueError when the boolean does not give one closed solid.
    """
    opt = options or TissueOptions()
    air = meshops.to_manifold(airway_v, airway_f)
    head = _grown_hull(airway_v, opt.margin).trim_by_plane((1.0, 0.0, 0.0), 0.0)
    cutters = [air]
    for ell in nostrils:
        ring = ellipse_ring(ell, opt.ring_points)
        cutters.append(_prism(ring, -np.asarray(ell["normal"], float), opt.nostril_inset, opt.bore_length))
    for out in outlets or []:
        cutters.append(
            _prism(
                np.asarray(out["ring"], float),
                np.asarray(out["outward"], float),
                opt.outlet_inset,
                opt.margin + opt.bore_length,
            )
        )
    tissue = meshops.boolean(head, cutters, "subtract")
    pieces = tissue.decompose()
    if not pieces:
        raise ValueError("tissue: the boolean difference is empty (the airway covers its own hull?)")
    vols = np.array([pc.volume() for pc in pieces])
    keep = int(np.argmax(vols))
    dropped = [float(x) for i, x in enumerate(vols) if i != keep]
    v, f = meshops.from_manifold(pieces[keep])
    v, f = meshops.canonical(v, f)
    report = {
        "tissue_volume_m3": float(vols[keep]),
        "tissue_faces": len(f),
        "dropped_tissue_pieces": len(dropped),
        "dropped_tissue_volume_m3": float(sum(dropped)),
        "genus": int(pieces[keep].genus()),
        "options": opt.key(),
    }
    return v, f, report
