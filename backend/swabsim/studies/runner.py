"""One entry point that runs a job of any kind: the CLI, the Dask tasks of the service and the tests
all call :func:`run_job`. It knows nothing of HTTP or databases: progress and cancellation come in as
callbacks, results go out as a :class:`JobOutput`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from .params import JOB_MODELS

__all__ = ["JobOutput", "JobCancelled", "run_job", "KINDS", "ProgressFn"]

ProgressFn = Callable[[float, str], None]


class JobCancelled(Exception):
    """Raised inside a job when its ``cancelled()`` callback turns true."""


@dataclass
class JobOutput:
    """What a job produces.

    summary: JSON-able result (for ``simulate``: the keys of ``swabsim simulate --json``).
    arrays: named numpy arrays (stored together as one NPZ).
    figures: name -> PNG bytes.
    files: name -> other artifacts (hull meshes .stl/.glb, trace .json, ...).
    """

    summary: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    figures: dict[str, bytes] = field(default_factory=dict)
    files: dict[str, bytes] = field(default_factory=dict)


Runner = Callable[..., JobOutput]
KINDS: dict[str, Runner] = {}


def kind(name: str):
    def deco(fn: Runner) -> Runner:
        KINDS[name] = fn
        return fn

    return deco


def run_job(
    kind_name: str,
    params: BaseModel | dict,
    *,
    progress: ProgressFn | None = None,
    cancelled: Callable[[], bool] | None = None,
    client: Any = None,
) -> JobOutput:
    """Run one job. ``params`` is the kind's model from :mod:`.params` (or a dict validated into it).
    ``client`` is an optional ``distributed.Client`` to fan chunks out on; None runs in-process."""
    _load_kinds()
    if kind_name not in KINDS:
        raise ValueError(f"kind: unknown job kind {kind_name!r}; known: {sorted(KINDS)}")
    model = JOB_MODELS[kind_name]
    if not isinstance(params, model):
        params = model.model_validate(params)
    return KINDS[kind_name](params, progress=progress or _noop, cancelled=cancelled or _never, client=client)


def _noop(_fraction: float, _message: str) -> None:
    return None


def _never() -> bool:
    return False


def _load_kinds() -> None:
    # each study module registers its kind on import
    from . import simulate_job  # noqa: F401

    for mod in ("optimize", "sweep", "perturb", "spans"):
        try:
            __import__(f"{__package__}.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.{mod}":
                raise
