"""Fixtures of the anatomy tests.

Every test session gets its own data folder (``SWABSIM_DATA_DIR``), so imports and builds never touch
a user's anatomies. The cache (tissue solids and SDF grids, content-addressed) stays where the
settings put it, so the phantom's 0.5 mm grid is built once per machine, not once per session.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from swabsim.settings import get_settings


@pytest.fixture(scope="session", autouse=True)
def data_dir(tmp_path_factory):
    cache = get_settings().resolved_cache_dir
    mp = pytest.MonkeyPatch()
    folder = tmp_path_factory.mktemp("swabsim-data")
    mp.setenv("SWABSIM_DATA_DIR", str(folder))
    mp.setenv("SWABSIM_CACHE_DIR", str(cache))
    from swabsim.anatomy import registry

    registry.clear_cache()
    yield folder
    registry.clear_cache()
    mp.undo()


#: the keys of a mesh anatomy's metadata (``swabsim anatomy show --json``)
METADATA_KEYS = (
    "name",
    "units",
    "provenance",
    "side",
    "nostril",
    "target",
    "palate_plane",
    "septum_plane",
    "columella",
    "ala",
    "reached",
    "mesh_sha256",
)


def with_fields(name: str):
    """The shipped anatomy ``name`` with its grid and exact fields loaded."""
    from swabsim.anatomy import get_anatomy

    a = get_anatomy(name)
    a.field("grid")
    a.field("exact")
    return a


@pytest.fixture(scope="session")
def phantom():
    """The shipped phantom anatomy, with its grid and exact fields loaded."""
    return with_fields("phantom")


@pytest.fixture(scope="session")
def shipped_meta():
    from swabsim.anatomy.store import shipped_dir

    return json.loads((shipped_dir() / "phantom.json").read_text())


@pytest.fixture(scope="session")
def airway():
    from swabsim.anatomy.store import read_stl, shipped_dir

    return read_stl(shipped_dir() / "phantom.stl")


@pytest.fixture(scope="session")
def tissue(phantom):
    ex = phantom.field("exact")
    return ex.vertices, ex.faces


@pytest.fixture(scope="session")
def pure_exact(tissue):
    """The exact field without the far-field screen (fcl for every point)."""
    from swabsim.anatomy.exact import ExactField

    return ExactField(*tissue)


def section_loops(v, f, x):
    """Closed (y, z) outlines of the airway's coronal section at depth x."""
    from swabsim.anatomy import meshops

    return [lp[:, 1:] for lp in meshops.plane_section_loops(v, f, [x, 0.0, 0.0], [1.0, 0.0, 0.0])]


def side_area(v, f, x, y_mid):
    """Cross-section area of the passage at depth x on the +y side of y_mid (the right side)."""
    from swabsim.anatomy import meshops

    total = 0.0
    for lp in section_loops(v, f, x):
        if lp[:, 0].mean() > y_mid:
            total += abs(meshops.polygon_area_moments(lp)[0])
    return total


def air_intervals_on_line(v, f, x, z):
    """Air intervals [(y0, y1), ...] along the line (x, *, z), from the coronal section at depth x."""
    ys = []
    for lp in section_loops(v, f, x):
        closed = np.vstack([lp, lp[:1]])
        for (y0, z0), (y1, z1) in itertools.pairwise(closed):
            if (z0 - z) * (z1 - z) < 0:
                ys.append(y0 + (z - z0) * (y1 - y0) / (z1 - z0))
    ys = sorted(ys)
    return list(zip(ys[0::2], ys[1::2]))
