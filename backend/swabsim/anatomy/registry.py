"""Find anatomies by name: analytic test geometries, shipped meshes (``meshes/``) and the ones
built or imported into the data folder."""

from __future__ import annotations

import functools

from . import store
from .analytic import analytic_anatomies
from .base import Anatomy

__all__ = ["UnknownAnatomyError", "get_anatomy", "list_anatomies"]


class UnknownAnatomyError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return self.args[0]


def _providers():
    """name -> constructor, in precedence order: analytic, then mesh-based (shipped, stored)."""
    names = dict(analytic_anatomies())
    names.update(store.mesh_anatomies())  # mesh-backed anatomies (phantom, built, imported)
    return names


@functools.lru_cache(maxsize=32)
def _load(name: str) -> Anatomy:
    return _providers()[name]()


_loaded_at = [store.generation()]


def get_anatomy(name: str) -> Anatomy:
    """The anatomy called ``name``; raises :class:`UnknownAnatomyError` naming the known ones. An
    anatomy stored or removed since (in this process) is loaded afresh."""
    if store.generation() != _loaded_at[0]:
        clear_cache()
    known = _providers()
    if name not in known:
        raise UnknownAnatomyError(f"anatomy: unknown anatomy {name!r}; known: {', '.join(sorted(known))}")
    return _load(name)


def list_anatomies() -> list[str]:
    return sorted(_providers())


def clear_cache() -> None:
    """Forget the loaded anatomies (after another process stored one under a name loaded here)."""
    _loaded_at[0] = store.generation()
    _load.cache_clear()
