"""Nasal cavity anatomies: analytic test geometries, the parametric phantom, mesh import,
collision fields and clinical landmarks.

Public entry points: :func:`get_anatomy` / :func:`list_anatomies` (by name), :func:`import_mesh`
(the import pipeline), :func:`build_phantom` (store a phantom variant), :func:`clearance` (rigid-line
clearance). Heavy dependencies (trimesh, manifold3d, python-fcl) load only when these are used.
"""

from .base import Anatomy, Ellipse
from .registry import UnknownAnatomyError, get_anatomy, list_anatomies

__all__ = [
    "Anatomy",
    "Ellipse",
    "UnknownAnatomyError",
    "build_phantom",
    "clearance",
    "get_anatomy",
    "import_mesh",
    "list_anatomies",
]


def import_mesh(path, name: str, **options):
    """Import an airway mesh file as a stored anatomy; see :func:`swabsim.anatomy.importer.import_mesh`."""
    from .importer import import_mesh as _impl

    return _impl(path, name=name, **options)


def build_phantom(params, name: str, **options):
    """Store a phantom variant; see :func:`swabsim.anatomy.importer.build_phantom`."""
    from .importer import build_phantom as _impl

    return _impl(params, name=name, **options)


def _clearance_api(anatomy, start, end, **options) -> dict:
    """Rigid-line clearance; see :func:`swabsim.anatomy.clearance.clearance`. ``anatomy``: an
    Anatomy or its name."""
    from .clearance import clearance as _impl

    if isinstance(anatomy, str):
        anatomy = get_anatomy(anatomy)
    return _impl(anatomy, start, end, **options)


# The submodule of the same name is light (numpy only): load it now, then bind the function. Loaded
# later, its import would rebind swabsim.anatomy.clearance to the module and break this API.
from . import clearance as _clearance_module  # noqa: F401  (loaded for its side effect, see above)

clearance = _clearance_api
clearance.__name__ = clearance.__qualname__ = "clearance"
