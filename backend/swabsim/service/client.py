"""A Python client of the swabsim REST API (httpx).

from swabsim.client import Client
c = Client("http://127.0.0.1:8000", token=None)
job = c.submit("simulate", anatomy="bent_tube", start=(0, 0, 0), end=(0.08, 0, 0.0105), force=0.05)
c.wait(job, progress=tqdm(total=1.0))        # or progress=lambda fraction, message: ...
summary = c.result(job); arrays = c.arrays(job); trace = c.trace(job)
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from typing import Any, Self

import httpx
import numpy as np

__all__ = ["TERMINAL", "ApiError", "Client", "JobFailed"]

TERMINAL = ("succeeded", "failed", "cancelled")


class ApiError(RuntimeError):
    """A non-2xx answer; ``status`` is the HTTP code and ``message`` the server's explanation."""

    def __init__(self, status: int, message: str, body: Any = None):
        super().__init__(f"HTTP {status}: {message}")
        self.status, self.message, self.body = status, message, body


class JobFailed(RuntimeError):
    """:meth:`Client.wait` with ``raise_on_failure``: the job failed or was cancelled."""

    def __init__(self, job: dict):
        super().__init__(f"job {job['id']} {job['state']}: {job.get('error') or job.get('message')}")
        self.job = job


def _vec(v):
    return None if v is None else [float(x) for x in v]


class Client:
    """``url``: the server's base URL (``SWABSIM_API_URL``); ``token``: ``SWABSIM_API_TOKEN`` if the
    server requires one. Methods raise :class:`ApiError` on a non-2xx answer."""

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        token: str | None = None,
        timeout: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.url = url.rstrip("/")
        self._http = httpx.Client(
            base_url=self.url + "/api/v1", headers=headers, timeout=timeout, transport=transport
        )
        self._root = httpx.Client(base_url=self.url, timeout=timeout, transport=transport)

    def __repr__(self) -> str:  # never show the token
        return f"Client({self.url!r})"

    def close(self) -> None:
        self._http.close()
        self._root.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- plumbing ---
    @staticmethod
    def _check(r: httpx.Response) -> httpx.Response:
        if r.is_success:
            return r
        try:
            body = r.json()
            msg = body.get("message") or body.get("detail") or r.text
        except ValueError:
            body, msg = None, r.text
        raise ApiError(r.status_code, msg if isinstance(msg, str) else str(msg), body)

    def _get(self, path: str, **params) -> httpx.Response:
        return self._check(self._http.get(path, params={k: v for k, v in params.items() if v is not None}))

    def _post(self, path: str, body: Any = None) -> httpx.Response:
        return self._check(self._http.post(path, json=body))

    # --- system ---
    def health(self) -> dict:
        return self._check(self._root.get("/health")).json()

    def ready(self) -> dict:
        """The readiness report (raises ApiError 503 when not ready)."""
        return self._check(self._root.get("/ready")).json()

    # --- jobs ---
    def submit(self, kind: str, **params) -> str:
        """Queue a job; ``params`` are the kind's fields (``anatomy``, ``start``, ``end``, ``force``,
        ``time_limit``, ``samples``, ``seed``, ...). Returns the job id."""
        return self._post(f"/jobs/{kind}", params).json()["id"]

    def get(self, job_id: str) -> dict:
        return self._get(f"/jobs/{job_id}").json()

    def jobs(
        self, state: str | None = None, kind: str | None = None, limit: int = 50, offset: int = 0
    ) -> dict:
        """``{"items": [...], "total", "limit", "offset"}``, newest first."""
        return self._get("/jobs", state=state, kind=kind, limit=limit, offset=offset).json()

    def cancel(self, job_id: str) -> dict:
        return self._post(f"/jobs/{job_id}/cancel").json()

    def wait(
        self,
        job_id: str,
        progress: Callable[[float, str], Any] | Any = None,
        timeout: float | None = None,
        poll: float = 10.0,
        raise_on_failure: bool = False,
    ) -> dict:
        """Wait until the job is terminal and return its record. Uses the server's long poll
        (``GET /jobs/{id}?revision=R&wait_s=poll``), so every change arrives at once.
        ``progress``: a callable ``(fraction, message)`` or a tqdm bar (its ``n`` is set to the
        fraction, ``total`` to 1)."""
        t0 = time.monotonic()
        job = self.get(job_id)
        last = None
        while True:
            key = (job["progress"], job.get("message"))
            if progress is not None and key != last:
                last = key
                self._report(progress, job)
            if job["state"] in TERMINAL:
                if raise_on_failure and job["state"] != "succeeded":
                    raise JobFailed(job)
                return job
            wait_s = poll
            if timeout is not None:
                left = timeout - (time.monotonic() - t0)
                if left <= 0:
                    raise TimeoutError(f"job {job_id} still {job['state']} after {timeout} s")
                wait_s = min(poll, left)
            job = self._get(
                f"/jobs/{job_id}", revision=job["revision"], wait_s=round(max(0.0, min(wait_s, 30.0)), 3)
            ).json()

    @staticmethod
    def _report(progress, job: dict) -> None:
        if hasattr(progress, "update") and hasattr(progress, "n"):  # tqdm
            if getattr(progress, "total", None) != 1.0:
                progress.total = 1.0
            progress.n = float(job["progress"])
            if job.get("message"):
                progress.set_description_str(job["message"], refresh=False)
            progress.refresh()
        else:
            progress(float(job["progress"]), job.get("message") or "")

    # --- results ---
    def result(self, job_id: str) -> dict:
        """The JSON summary (for simulate: the keys of ``swabsim simulate --json``)."""
        return self._get(f"/jobs/{job_id}/result").json()

    def arrays(self, job_id: str) -> dict:
        """The result arrays as ``{name: numpy array}``."""
        data = self._get(f"/jobs/{job_id}/result/arrays").content
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def figure(self, job_id: str, name: str) -> bytes:
        """A figure's PNG bytes."""
        return self._get(f"/jobs/{job_id}/result/figures/{name}").content

    def file(self, job_id: str, name: str) -> bytes:
        return self._get(f"/jobs/{job_id}/result/files/{name}").content

    def trace(self, job_id: str) -> dict:
        """The playback trace of a simulation (t, nodes, contact, forces, energy, ...)."""
        return self._get(f"/jobs/{job_id}/result/trace").json()

    # --- job kinds ---
    def kinds(self) -> dict:
        """``GET /kinds``: every job kind with its parameter schema, defaults and limits."""
        return self._get("/kinds").json()

    # --- anatomies and paths ---
    def anatomies(self) -> list[dict]:
        return self._get("/anatomies").json()

    def anatomy(self, name: str) -> dict:
        return self._get(f"/anatomies/{name}").json()

    def mesh(self, name: str, format: str = "stl") -> bytes:
        return self._get(f"/anatomies/{name}/mesh", format=format).content

    def pick(self, anatomy: str, origin, direction, ellipse: str = "nostril") -> dict:
        """Cast a ray on the nostril/target ellipse: ``{"point", "uv", "hit", "inside", "distance"}``."""
        return self._post(
            f"/anatomies/{anatomy}/pick",
            {"origin": _vec(origin), "direction": _vec(direction), "ellipse": ellipse},
        ).json()

    def clearance(self, anatomy: str, start, end) -> dict:
        return self._post(f"/anatomies/{anatomy}/clearance", {"start": _vec(start), "end": _vec(end)}).json()

    def resolve_path(
        self,
        anatomy: str,
        start,
        end=None,
        pitch_deg: float | None = None,
        yaw_deg: float | None = None,
        check: bool = True,
    ) -> dict:
        body = {
            "anatomy": anatomy,
            "start": _vec(start),
            "end": _vec(end),
            "pitch_deg": pitch_deg,
            "yaw_deg": yaw_deg,
        }
        r = self._http.post(
            "/paths/resolve",
            json={k: v for k, v in body.items() if v is not None},
            params={"check": str(check).lower()},
        )
        return self._check(r).json()

    def upload_anatomy(
        self,
        mesh,
        name: str,
        format: str | None = None,
        units: str | None = "mm",
        scale: float = 1.0,
        landmarks: dict | None = None,
        label: str | None = None,
    ) -> str:
        """Upload a mesh or a label volume (a path or bytes) to be imported as anatomy ``name``;
        returns the id of the ``import`` job. ``format`` defaults to the file's extension (stl, obj,
        ply; nii, nii.gz, nrrd); ``label`` (volumes: ``"1"``, ``"3,4,5"``, ``"all"``); ``units``
        None lets the server guess."""
        if isinstance(mesh, (bytes, bytearray)):
            data = bytes(mesh)
            fmt = format or "stl"
        else:
            with open(mesh, "rb") as fh:
                data = fh.read()
            low = str(mesh).lower()
            fmt = format or ("nii.gz" if low.endswith(".nii.gz") else low.rsplit(".", 1)[-1])
        params = {"name": name, "format": fmt, "units": units, "scale": scale, "label": label}
        params = {k: v for k, v in params.items() if v is not None}
        if landmarks is not None:
            params["landmarks"] = json.dumps(landmarks)
        r = self._http.post(
            "/anatomies", params=params, content=data, headers={"Content-Type": "application/octet-stream"}
        )
        return self._check(r).json()["id"]
