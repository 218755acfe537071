"""Background work of one tab: jobs submitted to the API and waited for, and the latest-wins worker
that keeps the clearance feedback instant while a point is dragged.

Nothing here blocks a viser callback: each job waits in its own daemon thread and reports through
the callbacks it was given (which update the tab's handles).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from swabsim.client import ApiError, Client

__all__ = ["JobCallbacks", "JobRunner", "LatestWorker", "api_message"]

log = logging.getLogger(__name__)


def api_message(exc: BaseException) -> str:
    """A one-line explanation of a failed API call for the GUI."""
    if isinstance(exc, ApiError):
        return f"{exc.message} (HTTP {exc.status})"
    name = type(exc).__name__
    if name in ("ConnectError", "ConnectTimeout", "ReadTimeout", "RemoteProtocolError"):
        return f"cannot reach the swabsim API ({name}); is `swabsim serve` running?"
    return f"{name}: {exc}"


@dataclass
class JobCallbacks:
    """What a :class:`JobRunner` calls, from its own thread.

    ``progress(fraction 0-1, message)``; ``done(job_id, job record)`` once it succeeded;
    ``failed(message)`` when the submit was refused, the job failed or was cancelled, or the API
    could not be reached."""

    progress: Callable[[float, str], Any]
    done: Callable[[str, dict], Any]
    failed: Callable[[str], Any]
    submitted: Callable[[str], Any] = field(default=lambda job_id: None)


class JobRunner:
    """Submit one job of ``kind`` and wait for it in a daemon thread."""

    def __init__(
        self,
        client: Client,
        kind: str,
        params: dict,
        callbacks: JobCallbacks,
        submit: Callable[[Client], str] | None = None,
    ):
        """``submit(client) -> job id`` replaces ``client.submit(kind, **params)`` (e.g. an upload)."""
        self.client, self.kind, self.params, self.cb = client, kind, params, callbacks
        self._submit = submit or (lambda c: c.submit(kind, **params))
        self.job_id: str | None = None
        self._cancel = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"swabsim-viewer-{kind}", daemon=True)

    def start(self) -> JobRunner:
        self.thread.start()
        return self

    @property
    def running(self) -> bool:
        return self.thread.is_alive()

    def cancel(self) -> None:
        """Ask the API to cancel the job (the wait then ends with state ``cancelled``)."""
        self._cancel.set()
        if self.job_id is not None:
            try:
                self.client.cancel(self.job_id)
            except Exception as exc:
                log.info("cancel %s: %s", self.job_id, exc)

    def _run(self) -> None:
        try:
            self.job_id = self._submit(self.client)
        except Exception as exc:
            self.cb.failed(f"{self.kind} refused: {api_message(exc)}")
            return
        self.cb.submitted(self.job_id)
        if self._cancel.is_set():
            self.cancel()
        try:
            job = self.client.wait(self.job_id, progress=self.cb.progress, poll=5.0)
        except Exception as exc:
            self.cb.failed(f"{self.kind} {self.job_id[:8]}: {api_message(exc)}")
            return
        if job["state"] == "succeeded":
            try:
                self.cb.done(self.job_id, job)
            except Exception as exc:
                log.exception("showing the result of %s", self.job_id)
                self.cb.failed(
                    f"{self.kind} {self.job_id[:8]} succeeded, but showing it failed: {api_message(exc)}"
                )
        else:
            reason = job.get("error") or job.get("message") or job["state"]
            self.cb.failed(f"{self.kind} {self.job_id[:8]} {job['state']}: {reason}")


class LatestWorker:
    """Runs ``fn(request)`` in one daemon thread for the newest request only: requests that arrive
    while it is busy replace each other, so dragging a point never queues up stale work."""

    def __init__(self, fn: Callable[[Any], Any], name: str = "swabsim-viewer-latest"):
        self._fn = fn
        self._cond = threading.Condition()
        self._pending: Any = None
        self._has = False
        self._stop = False
        self._idle = threading.Event()
        self._idle.set()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, request: Any) -> None:
        with self._cond:
            self._pending, self._has = request, True
            self._idle.clear()
            self._cond.notify()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()

    def wait_idle(self, timeout: float | None = None) -> bool:
        return self._idle.wait(timeout)

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._has and not self._stop:
                    self._idle.set()
                    self._cond.wait()
                if self._stop:
                    self._idle.set()
                    return
                request, self._has = self._pending, False
            try:
                self._fn(request)
            except Exception:
                log.exception("background request failed")
