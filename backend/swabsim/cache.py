"""A small content-addressed disk cache of numpy arrays (npz), used for propagators and SDF grids.

Writes are atomic (temporary file + rename), so a crash never leaves a half file that reads as valid;
an unreadable entry is treated as a miss and recomputed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .settings import get_settings

__all__ = ["cache_key", "cached_arrays"]

log = logging.getLogger(__name__)


def cache_key(payload: dict) -> str:
    """Stable hash of a JSON-serialisable description of what is cached."""
    text = json.dumps(payload, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def cached_arrays(
    namespace: str, key: str, compute: Callable[[], dict[str, np.ndarray]], directory: Path | None = None
) -> dict[str, np.ndarray]:
    """Return the arrays stored under ``namespace/key``, computing and storing them on a miss."""
    root = (directory or get_settings().resolved_cache_dir) / namespace
    path = root / f"{key}.npz"
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
        except Exception as exc:  # corrupt or truncated entry: recompute
            log.warning("cache entry %s unreadable (%s); recomputing", path, exc)
    arrays = compute()
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=root, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except OSError as exc:  # a read-only cache folder must not stop a simulation
        log.warning("could not write cache entry %s: %s", path, exc)
    return arrays
