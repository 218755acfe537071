"""swabsim's interactive viewer: a viser app that drives the swabsim REST API over HTTP.

``python -m swabsim_viewer --api http://127.0.0.1:8000 --port 8080`` (``swabsim serve`` starts it).
See docs/viewer.md. The implementation lives in private modules; this package re-exports the public
names only.
"""

from .app import ViewerApp, main

__all__ = ["ViewerApp", "main"]
