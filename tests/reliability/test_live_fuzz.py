"""Live fuzzing (issue 16): ``scripts/fuzz_api.py --live`` starts ``swabsim serve --workers 2`` (a
real Dask LocalCluster, free ports, a temporary data folder, a token, bounded queues) and runs the
schemathesis command line against it over HTTP, every phase, with a 10 s request timeout. Every
schemathesis error (a timeout, a dropped connection) fails the run, not only check failures; the
queue never exceeds its limit and /health answers within 1 s throughout. The bounded version (30 s
of fuzzing); the 10-minute run is ``scripts/fuzz_api.py --live --duration 600``."""

from __future__ import annotations

import fuzz_api


def test_live_stack_fuzz_no_errors_bounded_queue_responsive_health(tmp_path):
    rep = fuzz_api.live(
        duration=30, workers=2, examples=5, seed=0, max_queued_per_token=20, max_queued=30, workdir=tmp_path
    )
    summary = {k: v for k, v in rep.items() if k != "schemathesis_tail"}
    assert rep["cases"] >= 100, summary
    assert {"examples", "coverage", "fuzzing", "stateful"} <= set(rep["phases"]), summary
    assert rep["server_errors"] == 0, summary
    assert not rep["failures"], (summary, rep["schemathesis_tail"])
    assert not rep["errors"], (summary, rep["schemathesis_tail"])
    # jobs were queued, and refused once the queue was full
    assert rep["status_counts"].get("202", 0) > 0 and rep["status_counts"].get("429", 0) > 0, summary
    assert 0 < rep["max_unfinished"] <= rep["max_queued"], summary
    assert rep["health_samples"] >= 25 and not rep["health_errors"], summary
    assert rep["health_max_s"] < 1.0, summary
    assert rep["server_exit"] == 0, summary
