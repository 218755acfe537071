#!/usr/bin/env bash
# Install swabsim into .venv and start the API (:8000), the Dask worker pool and the viewer (:8080)
# on the embedded defaults (SQLite and results in the data folder, SWABSIM_DATA_DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -r requirements.lock
.venv/bin/python -m pip install -q --no-deps -e .
exec .venv/bin/swabsim serve "$@"
