"""Nasal cavity anatomies: analytic test geometries, the parametric phantom, mesh import,
collision fields and clinical landmarks.

Public entry points: :func:`get_anatomy` / :func:`list_anatomies` (by name), :func:`import_mesh`
(the import pipeline), :func:`build_phantom` (store a phantom variant), :func:`clearance` (rigid-line
clearance). Heavy dependencies (trimesh, manifold3d, python-fcl, the label-volume readers) load only
when these are used: ``import_mesh`` and ``build_phantom`` import the pipeline on their first call.
"""

from ._clearance import clearance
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
