"""What every panel of a tab shares: the :class:`Panel` base (its tab's session, state and scene
handles), the :func:`guarded` callback wrapper, input watching, and :class:`JobControls` (a job's
button, progress bar, status line and cancel button, and running the job in the background).
"""

from __future__ import annotations

import functools
import html
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from swabsim.client import ApiError

from ._jobs import JobCallbacks, JobRunner, api_message
from ._validate import InputError, checked

if TYPE_CHECKING:
    import viser

    from ._session import Session

__all__ = ["JobControls", "Panel", "from_user", "guarded"]

log = logging.getLogger(__name__)


def guarded(fn):
    """A GUI/scene callback that never raises into viser: refusals and API errors become the tab's
    message; anything else is logged and shown too."""

    @functools.wraps(fn)
    def wrapper(self: Panel, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except InputError as exc:
            self.say(str(exc), "error")
        except ApiError as exc:
            self.say(api_message(exc), "error")
        except Exception as exc:  # the tab keeps working
            log.exception("viewer callback %s", fn.__name__)
            self.say(f"{fn.__name__}: {api_message(exc)}", "error")

    return wrapper


def from_user(event) -> bool:
    """Whether a GUI event came from the browser (programmatic assignments have no client)."""
    return getattr(event, "client", None) is not None


class Panel:
    """One part of a tab's GUI. Subclasses build their inputs in :meth:`build` (inside the tab
    they belong to) and forget their results in :meth:`clear` (a new anatomy was loaded)."""

    def __init__(self, session: Session):
        self.session = session
        self.state = session.state
        self.scene = session.scene
        self.client: viser.ClientHandle = session.client
        self.gui = session.client.gui
        self.api = session.api
        self.limits = session.limits

    def say(self, text: str, level: str = "info") -> None:
        self.session.say(text, level)

    def check(self, name: str, label: str, value):
        """``value`` (in the unit shown) checked against the limit ``name`` (from the API)."""
        return checked(name, label, value, self.limits)

    def hint(self, name: str, what: str = "") -> str:
        """``what``, then the range of the limit ``name`` as shown, for an input's hint."""
        lim = self.limits[name]
        low, high = lim.shown
        unit = f" {lim.unit}" if lim.unit else ""
        span = f"{'above ' if lim.open_low else ''}{low:g} to {high:g}{unit}"
        return f"{what}, {span}" if what else span

    def build(self) -> None:  # pragma: no cover - every panel overrides it
        raise NotImplementedError

    def clear(self) -> None:
        """Forget and hide this panel's results (called when another anatomy is loaded)."""

    def watch(self, handle, name: str, label: str) -> None:
        """Check ``handle``'s value against the limit ``name`` whenever the user changes it (see
        :meth:`keep_valid`)."""
        self.keep_valid(handle, lambda: self.check(name, label, handle.value))

    def keep_valid(self, handle, check: Callable[[], Any]) -> None:
        """Run ``check()`` whenever the user changes ``handle``: a value it refuses (InputError) is
        reported and the input goes back to its last accepted value."""
        good = {"value": handle.value}

        def on_update(event) -> None:
            if not from_user(event):
                return
            try:
                check()
                good["value"] = handle.value
            except InputError as exc:
                handle.value = good["value"]
                self.say(str(exc), "error")

        handle.on_update(on_update)


class JobControls:
    """A job's button, progress bar, status line and (optionally) cancel button, added in that
    order; :meth:`run` submits a job of ``kind`` and waits for it in a background thread."""

    def __init__(self, panel: Panel, kind: str, label: str, color: str | None = None, cancel: bool = False):
        gui = panel.gui
        self.panel, self.kind = panel, kind
        self.button = gui.add_button(label, color=color, icon=None)
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.status = gui.add_html("")
        self.cancel = gui.add_button("Cancel", color="red", visible=False) if cancel else None
        if self.cancel is not None:
            self.cancel.on_click(lambda _: self.request_cancel())

    def request_cancel(self) -> None:
        r = self.panel.session.jobs.get(self.kind)
        if r is not None and r.running:
            r.cancel()
            self.panel.say(f"{self.kind}: cancel requested", "info")

    def run(
        self,
        params: dict,
        done: Callable[[str, dict], Any],
        on_message: Callable[[str], Any] | None = None,
        submit: Callable[[Any], str] | None = None,
    ) -> None:
        """Submit ``params`` as a job of this kind (or call ``submit(client) -> job id``);
        ``done(job_id, job)`` shows its result; ``on_message(text)`` sees every progress message."""
        session, kind = self.panel.session, self.kind
        running = session.jobs.get(kind)
        if running is not None and running.running:
            raise InputError(f"a {kind} job is already running in this tab; wait or cancel it")
        self.button.disabled = True
        self.progress.value, self.progress.visible = 0.0, True
        if self.cancel is not None:
            self.cancel.visible = True
        self.status.content = f"<small>{kind}: submitting...</small>"

        def progress(fraction: float, message: str) -> None:
            self.progress.value = float(min(max(fraction, 0.0), 1.0) * 100.0)
            self.status.content = f"<small>{kind}: {html.escape(message)} ({fraction * 100:.0f} %)</small>"
            if on_message is not None:
                on_message(message)

        def finish() -> None:
            self.button.disabled = False
            self.progress.visible = False
            if self.cancel is not None:
                self.cancel.visible = False

        def ok(job_id: str, job: dict) -> None:
            try:
                done(job_id, job)
                self.status.content = (
                    f"<small style='color:#17803a'>{kind} {job_id[:8]} succeeded "
                    f"in {job.get('run_s') or 0:.1f} s</small>"
                )
            finally:
                finish()

        def failed(message: str) -> None:
            finish()
            self.status.content = (
                f"<div style='color:#c01818;font-size:0.85em'>&#9888; {html.escape(message)}</div>"
            )
            session.say(message, "error")

        runner = JobRunner(
            session.app.make_client(long=True),
            kind,
            params,
            JobCallbacks(progress=progress, done=ok, failed=failed),
            submit=submit,
        )
        session.jobs[kind] = runner
        runner.start()
