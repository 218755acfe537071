"""Find anatomies by name: analytic test geometries, shipped meshes (``meshes/``) and the ones
built or imported into the data folder."""

from __future__ import annotations

import functools

from .analytic import analytic_anatomies
from .base import Anatomy

__all__ = ["UnknownAnatomyError", "get_anatomy", "list_anatomies"]


class UnknownAnatomyError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return self.args[0]


def _providers():
    """name -> constructor, in precedence order: analytic, then mesh-based (shipped, stored)."""
    names = dict(analytic_anatomies())
    from .store import mesh_anatomies  # mesh-backed anatomies (phantom, built, imported)

    names.update(mesh_anatomies())
    return names


@functools.lru_cache(maxsize=32)
def _load(name: str) -> Anatomy:
    return _providers()[name]()


def get_anatomy(name: str) -> Anatomy:
    """The anatomy called ``name``; raises :class:`UnknownAnatomyError` naming the known ones."""
    known = _providers()
    if name not in known:
        raise UnknownAnatomyError(f"anatomy: unknown anatomy {name!r}; known: {', '.join(sorted(known))}")
    return _load(name)


def list_anatomies() -> list[str]:
    return sorted(_providers())


def clear_cache() -> None:
    _load.cache_clear()
