"""The FastAPI application: :func:`create_app` wires the config, the job store (migrated on start),
the executor on the Dask pool, the routers, CORS, body limits and the error handlers."""

from __future__ import annotations

import contextlib
import logging
import time

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.cors import CORSMiddleware

from .. import __version__
from ..anatomy import clearance, get_anatomy, list_anatomies
from . import db
from .api.deps import ServiceState, check_token
from .api.errors import error_responses, install_error_handlers
from .api.routes import anatomies, jobs, kinds, paths, results, system
from .core.config import ServiceConfig, load_config
from .executor import Executor
from .metrics import make_registry

__all__ = ["API_PREFIX", "create_app", "warm_anatomies"]

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
JSON_BODY_LIMIT = 1024 * 1024  # bytes, every route but the upload


def warm_anatomies() -> None:
    """Load every registered anatomy and run one clearance query on it (``swabsim serve`` does this
    before it listens): the first clearance of an anatomy builds its collision model (6 s for the
    phantom) and the first job's validation loads the anatomy, which held the API's GIL for seconds
    and made the first such request time out under load (live fuzzing, issue 16)."""
    try:
        for name in list_anatomies():
            try:
                a = get_anatomy(name)
                clearance(a, a.nostril.center, a.target_ellipse.center)
            except Exception as exc:
                log.info("warm-up of anatomy %s skipped: %s", name, exc)
    except Exception as exc:
        log.info("anatomy warm-up skipped: %s", exc)


def create_app(
    config: ServiceConfig | None = None, *, scheduler=None, n_workers: int | None = None
) -> FastAPI:
    """The app. ``scheduler``: a Dask scheduler address or cluster object; default the config's
    (``SWABSIM_DASK_SCHEDULER``) or else a LocalCluster of ``n_workers`` processes started with
    the app. The job store is migrated and unfinished jobs are resubmitted on start."""
    config = config or load_config()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        await run_in_threadpool(db.migrate, config.database_url)
        executor = Executor(config, scheduler=scheduler, n_workers=n_workers)
        engine = db.get_engine(config.database_url)
        state = ServiceState(config=config, engine=engine, executor=executor)
        state.metrics_registry = make_registry(engine, executor)
        app.state.swabsim = state
        executor.start()
        log.info(
            "swabsim API up",
            extra={"database": engine.url.get_backend_name(), "data_dir": str(config.data_dir)},
        )
        try:
            yield
        finally:
            await run_in_threadpool(executor.close)
            log.info("swabsim API stopped")

    app = FastAPI(
        title="swabsim",
        version=__version__,
        description=(
            "Simulate and optimise nasopharyngeal swab insertion paths. Jobs run on a Dask worker pool; "
            "records live in SQL (SQLite by default, PostgreSQL at scale). SI units throughout. When "
            "SWABSIM_API_TOKEN is set, every request that is not GET/HEAD/OPTIONS needs "
            "`Authorization: Bearer <token>`."
        ),
        lifespan=lifespan,
        dependencies=[Depends(check_token)],
        # uvicorn (h11) answers 400 to a request it cannot parse, before any route: every operation
        responses=error_responses(400),
    )
    install_error_handlers(app)
    if config.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(config.cors_origins),
            allow_methods=["*"],
            allow_headers=["Authorization", "Content-Type"],
            allow_credentials=False,
        )

    @app.middleware("http")
    async def _request_log(request: Request, call_next):
        t0 = time.perf_counter()
        response = await call_next(request)
        dt = time.perf_counter() - t0
        if dt > 1.0 or response.status_code >= 500:
            log.warning(
                "slow or failed request",
                extra={
                    "method": request.method,
                    "path": request.url.path,
                    "status": response.status_code,
                    "seconds": round(dt, 3),
                },
            )
        return response

    api = APIRouter(prefix=API_PREFIX)
    for module in (jobs, kinds, results, anatomies, paths):
        api.include_router(module.router, max_body_size=JSON_BODY_LIMIT)
    # the upload streams its body and enforces SWABSIM_MAX_UPLOAD_BYTES itself (plus 413 from here)
    api.include_router(anatomies.upload_router, max_body_size=config.max_upload_bytes + 1)
    app.include_router(api)
    app.include_router(system.router, max_body_size=JSON_BODY_LIMIT)
    return app
