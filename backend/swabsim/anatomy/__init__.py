"""Nasal cavity anatomies: analytic test geometries, the parametric phantom, mesh import,
collision fields and clinical landmarks."""

from .base import Anatomy, Ellipse
from .registry import UnknownAnatomyError, get_anatomy, list_anatomies

__all__ = ["Anatomy", "Ellipse", "get_anatomy", "list_anatomies", "UnknownAnatomyError"]
