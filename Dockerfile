# One image for every Python service of docker-compose.yml: the API (`swabsim serve`), the Dask
# scheduler and workers (`dask scheduler`, `dask worker`) and the viewer (`python -m swabsim_viewer`).
# It installs requirements.lock, the same pinned set the README's scripts (scripts/start.sh,
# scripts/test.sh) install, then swabsim itself without dependencies, as they do.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SWABSIM_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/data/cache/numba

WORKDIR /app

# the pinned dependencies first: this layer is rebuilt only when the lock file changes
COPY requirements.lock ./
RUN pip install -r requirements.lock

COPY pyproject.toml README.md ./
COPY backend ./backend
COPY frontend ./frontend
COPY meshes ./meshes
RUN pip install --no-deps -e . \
    && useradd --create-home --uid 1000 --shell /usr/sbin/nologin swabsim \
    && mkdir -p /data \
    && chown swabsim:swabsim /data

# results, uploads, imported anatomies and caches live in /data (a volume shared by the API and
# the workers); compiled numba kernels are cached there too, so a new worker does not recompile
VOLUME ["/data"]
USER swabsim
EXPOSE 8000 8080 8786 8787

CMD ["swabsim", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-viewer"]
