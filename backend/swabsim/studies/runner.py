"""One entry point that runs a job of any kind: the CLI, the Dask tasks of the service and the tests
all call :func:`run_job`. It knows nothing of HTTP or databases: progress and cancellation come in as
callbacks, results go out as a :class:`JobOutput`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from . import kinds as _kinds
from .kinds import JobCancelled, JobOutput, kind
from .simulate_job import run_record

__all__ = ["JobCancelled", "JobOutput", "ProgressFn", "kind", "run_job"]

ProgressFn = Callable[[float, str], None]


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
        out.summary.update(run_record(params))  # the engine's values, whatever the kind wrote there
    return out


def _noop(_fraction: float, _message: str) -> None:
    return None


def _never() -> bool:
    return False
