"""A small synthetic label volume laid out like a NasalSeg case (labels 3 and 4: the right and left
nasal cavities, 5: the nasopharynx; 1 and 2: maxillary sinuses), on a cropped, anisotropic grid
(0.6 x 0.6 x 1.5 mm, NRRD space left-posterior-superior), with a thin septum where the cavities touch
and a detached island. Header faults (reversed up-down axis, wrong slice spacing) can be written."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SPACING = (0.6, 0.6, 1.5)
EXTENT_MM = (50.0, 108.0, 63.0)  # left-right, front-back, up-down
TIP_Y_MM = 5.0  # the nose tip's depth in the volume (front crop margin)
TARGET_WALL_Y_MM = 96.0  # the posterior nasopharyngeal wall


def label_array(touching: bool = True, island: bool = True) -> np.ndarray:
    """(I, J, K) int16 labels; axes L, P, S increasing with the index."""
    shape = [round(e / s) for e, s in zip(EXTENT_MM, SPACING)]
    x, y, z = np.meshgrid(
        *[(np.arange(n) + 0.5) * s for n, s in zip(shape, SPACING)], indexing="ij", sparse=True
    )
    lab = np.zeros(shape, np.int16)
    floor = 15.0
    for value, (x0, x1) in ((3, (15.0, 23.5)), (4, (26.5, 35.0))):
        # the cavity: a tall slit from 15 mm behind the tip to the choanae (75 mm), floor at 15 mm
        cav = (x >= x0) & (x <= x1) & (y >= TIP_Y_MM + 10) & (y <= 78.0) & (z >= floor) & (z <= 55.0)
        # the vestibule: low and short, opening downward at the front
        vest = (
            (x >= x0 + 1) & (x <= x1 - 1) & (y >= TIP_Y_MM) & (y < TIP_Y_MM + 10) & (z >= 10.0) & (z <= 25.0)
        )
        lab[cav | vest] = value
    if touching:
        # the septum thinner than a voxel 30-40 mm behind the tip: the labels meet
        thin = (x > 23.5) & (x < 26.5) & (y >= 35.0) & (y <= 45.0) & (z >= 30.0) & (z <= 40.0)
        lab[thin & (x < 25.0)] = 3
        lab[thin & (x >= 25.0)] = 4
    ph = (x >= 14.0) & (x <= 36.0) & (y > 74.0) & (y < TARGET_WALL_Y_MM) & (z <= 45.0)
    lab[ph] = 5
    for value, (x0, x1) in ((1, (2.0, 12.0)), (2, (38.0, 48.0))):
        lab[(x >= x0) & (x <= x1) & (y >= 30.0) & (y <= 60.0) & (z >= 20.0) & (z <= 45.0)] = value
    if island:
        lab[(x >= 40.0) & (x <= 42.0) & (y >= 90.0) & (y <= 92.0) & (z >= 55.0) & (z <= 58.0)] = 4
    return lab


def write_nrrd(path: Path, lab: np.ndarray | None = None, fault: str | None = None) -> Path:
    """Write as NRRD (LPS). ``fault``: None, "reversed_z" (the header says the slices go down, the
    voxels are in the usual order) or "slice_spacing" (1.0 mm written for 1.5 mm slices)."""
    import nrrd

    lab = label_array() if lab is None else lab
    sp = list(SPACING)
    origin = [-150.0, -300.0, -500.0]
    dirs = np.diag(sp)
    if fault == "reversed_z":
        dirs[2, 2] = -sp[2]
        origin[2] = -350.0
    elif fault == "slice_spacing":
        dirs[2, 2] = 1.0
    elif fault is not None:
        raise ValueError(fault)
    header = {
        "space": "left-posterior-superior",
        "space directions": dirs,
        "space origin": np.asarray(origin),
        "encoding": "gzip",
    }
    nrrd.write(str(path), lab, header)
    return Path(path)
