"""``swabsim serve``: the API (uvicorn), the Dask worker pool (a LocalCluster of K processes, or the
external scheduler at ``SWABSIM_DASK_SCHEDULER``) and the viewer (a subprocess), shut down together
on Ctrl-C or SIGTERM."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time

import uvicorn
from distributed import LocalCluster

from ..physics.warmup import warmup
from .core.config import load_config
from .core.logging import configure_logging
from .main import create_app, warm_anatomies

__all__ = ["serve"]

log = logging.getLogger(__name__)


def _start_viewer(api_url: str, port: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "swabsim_viewer", "--api", api_url, "--port", str(port)]
    log.info("starting the viewer", extra={"port": port})
    return subprocess.Popen(cmd, env=os.environ.copy())


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def _raise_exit(signum, _frame):
    raise SystemExit(128 + signum)


def serve(
    host: str = "127.0.0.1",
    port: int = 8000,
    viewer_port: int = 8080,
    workers: int | None = None,
    viewer: bool = True,
) -> int:
    """Run until interrupted. Returns the exit code."""
    config = load_config()
    configure_logging(config.log_level, config.log_json, secrets=list(config.tokens().values()))
    cluster = None
    scheduler = config.dask_scheduler
    viewer_proc = None
    # uvicorn re-raises SIGTERM after its graceful shutdown: make that an exception so `finally` runs
    previous = signal.signal(signal.SIGTERM, _raise_exit)
    try:
        # compile (or load) the engine's kernels before the workers start, so that no worker compiles
        # them itself while holding the GIL on its first job (10-20 s cold; well under 1 s cached)
        log.info("engine kernels ready", extra={"seconds": round(warmup(), 2)})
        if scheduler is None:
            n = workers or config.workers or os.cpu_count() or 1
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
            )
            scheduler = cluster
            log.info("LocalCluster started", extra={"workers": n, "scheduler": cluster.scheduler_address})
        else:
            log.info("using the external Dask scheduler", extra={"scheduler": scheduler})
        app = create_app(config, scheduler=scheduler)
        # build the OpenAPI schema and load the anatomies now, not in the first requests' time
        t0 = time.perf_counter()
        app.openapi()
        warm_anatomies()
        log.info("schema and anatomies ready", extra={"seconds": round(time.perf_counter() - t0, 2)})
        if viewer:
            api_host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
            viewer_proc = _start_viewer(f"http://{api_host}:{port}", viewer_port)
        server = uvicorn.Server(
            uvicorn.Config(
                app, host=host, port=port, log_config=None, access_log=False, timeout_graceful_shutdown=10
            )
        )
        server.run()
        return 0
    except (KeyboardInterrupt, SystemExit):
        return 0
    finally:
        _stop(viewer_proc)
        if cluster is not None:
            try:
                cluster.close(timeout=20)
            except Exception as exc:  # pragma: no cover
                log.warning("closing the LocalCluster: %s", exc)
        signal.signal(signal.SIGTERM, previous)
        log.info("swabsim serve stopped")
