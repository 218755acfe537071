"""``python -m swabsim_viewer --api URL --port P`` (what ``swabsim serve`` starts) serves the app and
stops cleanly on SIGTERM."""

from __future__ import annotations

import subprocess
import sys
import time

import httpx

from .conftest import _free_port


def test_module_entry_serves_and_stops(api_url):
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swabsim_viewer", "--api", api_url, "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stdout.read().decode(errors="replace")
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/", timeout=2)
                break
            except httpx.HTTPError:
                assert time.monotonic() < deadline, "the viewer did not start"
                time.sleep(0.3)
        assert r.status_code == 200 and "<html" in r.text.lower()
    finally:
        proc.terminate()
        assert proc.wait(30) == 0
