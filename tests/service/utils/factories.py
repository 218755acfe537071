"""Request bodies and helpers shared by the service tests."""

from __future__ import annotations

import socket
import time

TERMINAL = ("succeeded", "failed", "cancelled")


def target_center(anatomy: str) -> list[float]:
    from swabsim.anatomy import get_anatomy

    return [float(x) for x in get_anatomy(anatomy).target_ellipse.center]


def simulate_body(anatomy: str = "bent_tube", **kw) -> dict:
    """A valid simulate request: from the nostril centre to the target centre."""
    body = {
        "anatomy": anatomy,
        "start": [0.0, 0.0, 0.0],
        "end": target_center(anatomy),
        "force": 0.05,
        "time_limit": 0.5,
    }
    body.update(kw)
    return body


def long_simulate_body(time_limit: float = 20.0) -> dict:
    """A simulation that runs for seconds: 101 nodes pushing against the half-space wall, which never
    arrives, so it runs to ``time_limit``. On the mucosa law with a 1000 s relaxation time: the engine
    ends a swab at rest early only once its tissue has relaxed, which this one never does within the run
    (on the paper's law it came to rest and ended within a second)."""
    return simulate_body(
        "halfspace",
        time_limit=time_limit,
        trace_every=0.1,
        nodes=101,
        tissue="mucosa",
        relaxation_time=1000.0,
    )


def wait_job(get, job_id: str, states=TERMINAL, timeout: float = 60.0, cond=None) -> dict:
    """Poll ``get(job_id) -> dict`` until its state is in ``states`` (and ``cond(job)``)."""
    t_end = time.monotonic() + timeout
    while True:
        job = get(job_id)
        if job["state"] in states and (cond is None or cond(job)):
            return job
        if job["state"] in TERMINAL and job["state"] not in states:
            raise AssertionError(f"job {job_id} ended {job['state']} while waiting for {states}: {job}")
        if time.monotonic() > t_end:
            raise AssertionError(
                f"job {job_id} still {job['state']} (progress {job['progress']}) after {timeout} s: {job}"
            )
        time.sleep(0.05)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
