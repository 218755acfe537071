"""One entry point that runs a job of any kind: the CLI, the Dask tasks of the service and the tests
all call :func:`run_job`. It knows nothing of HTTP or databases: progress and cancellation come in as
callbacks, results go out as a :class:`JobOutput`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from . import kinds as _kinds
from .kinds import kind

__all__ = ["KINDS", "JobCancelled", "JobOutput", "ProgressFn", "kind", "run_job"]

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


class _RunFunctions(Mapping):
    """kind name -> run function (a view of the job-kind table, :mod:`swabsim.studies.kinds`)."""

    def __getitem__(self, name: str):
        return _kinds.load()[name].run

    def __iter__(self):
        return iter(_kinds.load())

    def __len__(self) -> int:
        return len(_kinds.load())


KINDS: Mapping[str, Callable[..., JobOutput]] = _RunFunctions()


def run_job(
    kind_name: str,
    params: BaseModel | dict,
    *,
    progress: ProgressFn | None = None,
    cancelled: Callable[[], bool] | None = None,
    client: Any = None,
) -> JobOutput:
    """Run one job. ``params`` is the kind's model from :mod:`.params` (or a dict validated into it).
    ``client`` is an optional ``distributed.Client`` to fan chunks out on; None runs in-process.
    A kind that simulates gets the tissue and swab it ran with recorded in its summary
    (``tissue``, ``swab``)."""
    k = _kinds.get(kind_name)
    if not isinstance(params, k.params):
        params = k.params.model_validate(params)
    out = k.run(params, progress=progress or _noop, cancelled=cancelled or _never, client=client)
    if k.simulates:
        from .simulate_job import run_record

        out.summary.update(run_record(params))  # the engine's values, whatever the kind wrote there
    return out


def _noop(_fraction: float, _message: str) -> None:
    return None


def _never() -> bool:
    return False


def _load_kinds() -> None:
    """Import every study module (each registers its kinds); see :func:`swabsim.studies.kinds.load`."""
    _kinds.load()
