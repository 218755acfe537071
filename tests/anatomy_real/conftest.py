"""The real CBCT airway (../shared/anatomy/, never copied into the repository), imported once a session."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "anatomy" / "cbct_upper_airway_label.nii.gz"
SKIP_REASON = f"the real CBCT case is absent ({REAL}); it lives in ../shared/anatomy/ beside the repository"


def cbct_axes(vol) -> dict:
    """The real CBCT volume's array axes for :func:`~swabsim.anatomy.volume_septum.close_septal_leaks`:
    left-right, front-back, up-down in index order, the nose tip at front-back index 50, 0.5 mm voxels."""
    from swabsim.anatomy.volume import anatomical_axes

    ax = anatomical_axes(vol)
    return {
        "lr": 0,
        "ap": 1,
        "si": 2,
        "tip": 50,
        "ap_sign": 1,
        "sp": 0.5,
        "lr_sign": ax["lr_sign"],
        "si_sign": 1,
    }


@pytest.fixture(scope="session", autouse=True)
def real_data_dir(tmp_path_factory):
    from swabsim.settings import get_settings

    cache = get_settings().resolved_cache_dir
    mp = pytest.MonkeyPatch()
    mp.setenv("SWABSIM_DATA_DIR", str(tmp_path_factory.mktemp("swabsim-real")))
    mp.setenv("SWABSIM_CACHE_DIR", str(cache))
    from swabsim.anatomy import registry

    registry.clear_cache()
    yield
    registry.clear_cache()
    mp.undo()


@pytest.fixture(scope="session")
def real_path():
    if not REAL.is_file():
        pytest.skip(SKIP_REASON)
    return REAL


@pytest.fixture(scope="session")
def real_surface(real_path):
    """The reader's output: (SurfaceInput in LPS mm, the volume's landmarks in LPS mm, (wall s, CPU s))."""
    from swabsim.anatomy.importer import read_surface

    t0, c0 = time.perf_counter(), time.process_time()
    surf = read_surface(real_path, reader_options={"side": "right"})
    marks = surf.source.pop("landmarks")
    return surf, marks, (time.perf_counter() - t0, time.process_time() - c0)


@pytest.fixture(scope="session")
def real_import(real_surface):
    """(ImportResult, (wall s, CPU s)): the case imported without the collision grid (built on first
    use), as ``import_mesh`` does (read, then the pipeline). The CPU time is the process's own: on a
    shared 2-core machine the wall time also counts the other jobs."""
    from swabsim.anatomy.importer import import_surface

    surf, marks, (wall0, cpu0) = real_surface
    t0, c0 = time.perf_counter(), time.process_time()
    res = import_surface(surf, "cbct_real", landmarks=marks, build_fields=False)
    return res, (wall0 + time.perf_counter() - t0, cpu0 + time.process_time() - c0)


@pytest.fixture(scope="session")
def real_anatomy(real_import):
    """The imported case with its grid field loaded (built once per machine, then cached)."""
    from swabsim.anatomy import get_anatomy

    a = get_anatomy(real_import[0].name)
    a.field("grid")
    return a
