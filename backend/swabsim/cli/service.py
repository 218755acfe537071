"""``swabsim serve`` (API + worker pool + viewer) and the API's command-line client: ``swabsim
submit <kind>``, ``swabsim jobs``, ``swabsim result ID``. The client commands find the server at
``SWABSIM_API_URL`` (default http://127.0.0.1:8000) and send ``SWABSIM_API_TOKEN`` when set."""

from __future__ import annotations

import json
import sys

from tqdm import tqdm

from ..settings import get_settings
from ..studies import kinds
from ._common import CLIError, emit
from ._kinds import add_model_flags, model_values

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("serve", help="start the REST API, the Dask worker pool and the viewer")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="API port (default 8000)")
    p.add_argument("--viewer-port", type=int, default=8080, help="viewer port (default 8080)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="LocalCluster worker processes (default: SWABSIM_WORKERS or the core count); "
        "ignored with SWABSIM_DASK_SCHEDULER",
    )
    p.add_argument("--no-viewer", action="store_true", help="do not start the viewer")
    p.set_defaults(func=_serve)

    table = kinds.load()
    p = sub.add_parser(
        "submit", help="submit a job to the API (GET /api/v1/kinds lists every kind and field)"
    )
    p.add_argument("kind", help=", ".join(table))
    p.add_argument(
        "--json-body", default=None, metavar="JSON", help="the request body as JSON (flags override it)"
    )
    p.add_argument("--wait", action="store_true", help="wait (progress on stderr) and print the result")
    p.add_argument("--json", action="store_true", help="print JSON")
    taken = {"--json", "--json-body", "--wait"}
    for name, k in table.items():  # every field of every kind the command line can express
        add_model_flags(p, k.params, group_title=name, taken=taken)
    p.set_defaults(func=_submit)

    p = sub.add_parser("jobs", help="list jobs on the API (newest first)")
    p.add_argument("--state", default=None, choices=["queued", "running", "succeeded", "failed", "cancelled"])
    p.add_argument("--kind", default=None)
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--offset", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_jobs)

    p = sub.add_parser("result", help="print a job's result summary")
    p.add_argument("id")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_result)


def _client():
    from ..service.client import Client

    s = get_settings()
    return Client(s.api_url, token=s.api_token)


def _call(fn, *args, **kw):
    import httpx

    from ..service.client import ApiError

    try:
        return fn(*args, **kw)
    except ApiError as exc:
        if 400 <= exc.status < 500:
            raise CLIError(exc.message) from None
        raise
    except httpx.TransportError as exc:
        raise CLIError(
            f"cannot reach the API ({exc}); is `swabsim serve` running? (SWABSIM_API_URL)"
        ) from None


def _serve(args) -> int:
    from ..service.serve import serve

    return serve(
        host=args.host,
        port=args.port,
        viewer_port=args.viewer_port,
        workers=args.workers,
        viewer=not args.no_viewer,
    )


def _body(args) -> dict:
    body: dict = {}
    if args.json_body:
        try:
            body = json.loads(args.json_body)
        except json.JSONDecodeError as exc:
            raise CLIError(f"--json-body: not valid JSON ({exc})") from None
        if not isinstance(body, dict):
            raise CLIError("--json-body: must be a JSON object")
    for k in kinds.load().values():  # the flags given, as the kinds' fields (flags override --json-body)
        body.update(
            {f: list(v) if isinstance(v, tuple) else v for f, v in model_values(args, k.params).items()}
        )
    return body


def _submit(args) -> int:
    c = _client()
    job_id = _call(c.submit, args.kind, **_body(args))
    if not args.wait:
        emit({"id": job_id}, args.json, text=job_id)
        return 0
    with tqdm(total=1.0, file=sys.stderr, bar_format="{l_bar}{bar}| {n:.2f}/1", disable=args.json) as bar:
        job = _call(c.wait, job_id, progress=bar)
    if job["state"] != "succeeded":
        raise CLIError(f"job {job_id} {job['state']}: {job.get('error') or job.get('message')}")
    emit(_call(c.result, job_id), args.json)
    return 0


def _jobs(args) -> int:
    page = _call(_client().jobs, state=args.state, kind=args.kind, limit=args.limit, offset=args.offset)
    lines = [f"{'id':32s}  {'kind':9s} {'state':10s} {'progress':>8s}  created"]
    for j in page["items"]:
        lines.append(
            f"{j['id']:32s}  {j['kind']:9s} {j['state']:10s} {j['progress']:8.2f}  {j['created_at']}"
        )
    lines.append(f"({len(page['items'])} of {page['total']})")
    emit(page, args.json, text="\n".join(lines))
    return 0


def _result(args) -> int:
    summary = _call(_client().result, args.id)
    text = "\n".join(
        f"{k}: {json.dumps(v) if isinstance(v, (list, dict)) else v}" for k, v in summary.items()
    )
    emit(summary, args.json, text=text)
    return 0
