#!/usr/bin/env bash
# Install everything the test suite needs into .venv and run it. Works on a fresh Debian machine.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1; then
  # the browser tests drive Debian's chromium (no browser download)
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -r requirements.lock
.venv/bin/python -m pip install -q --no-deps -e .
# compile the engine's kernels once: a cold compile holds the GIL for 10-20 s in whichever service
# worker first runs a job (its cancel monitor would stall); afterwards every process loads the cache
.venv/bin/swabsim warmup
# lint: the tree must be clean under the project's ruff rules (pyproject.toml) and formatted
.venv/bin/ruff check .
.venv/bin/ruff format --check .
exec .venv/bin/python -m pytest "$@"
