# swabsim for a team: the REST API, a Dask scheduler, Dask workers (scalable), the viewer and
# PostgreSQL, all from one image (Dockerfile).
#
#   cp .env.example .env        # then set POSTGRES_PASSWORD and SWABSIM_API_TOKEN in .env
#   docker compose up -d --build --scale dask-worker=4
#
# API http://127.0.0.1:8000 (OpenAPI at /docs), viewer http://127.0.0.1:8080. Every variable, the
# backups and the upgrades are in docs/operations.md. The file holds no secret: the two it needs
# are required variables (${VAR:?}) that come from .env.

name: swabsim

x-swabsim-image: &swabsim-image
  build: .
  image: swabsim:latest
  restart: unless-stopped

x-logging: &logging
  SWABSIM_LOG_LEVEL: ${SWABSIM_LOG_LEVEL:-INFO}
  SWABSIM_LOG_JSON: "true"

services:
  postgres:
    image: postgres:17
    restart: unless-stopped
    environment:
      POSTGRES_USER: swabsim
      POSTGRES_DB: swabsim
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (see .env.example)}
    volumes:
      - swabsim-pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U swabsim -d swabsim"]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 10s

  dask-scheduler:
    <<: *swabsim-image
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8787/health', timeout=4)"
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 10s

  dask-worker:
    # one single-threaded worker process per container (jobs are single-threaded numerics):
    # `docker compose up --scale dask-worker=N` runs N job slots
    <<: *swabsim-image
    command:
      - dask
      - worker
      - tcp://dask-scheduler:8786
      - --nworkers
      - "1"
      - --nthreads
      - "1"
      - --dashboard-address
      - ":8788"
    environment:
      <<: *logging
      SWABSIM_DATA_DIR: /data
    volumes:
      - swabsim-data:/data
    depends_on:
      dask-scheduler:
        condition: service_healthy
      postgres:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8788/health', timeout=4)"
      interval: 10s
      timeout: 5s
      retries: 10
      start_period: 30s

  api:
    <<: *swabsim-image
    command: ["swabsim", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-viewer"]
    stop_grace_period: 30s
    environment:
      <<: *logging
      SWABSIM_DATA_DIR: /data
      SWABSIM_DATABASE_URL: postgresql://swabsim:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (see .env.example)}@postgres:5432/swabsim
      SWABSIM_DASK_SCHEDULER: tcp://dask-scheduler:8786
      SWABSIM_API_TOKEN: ${SWABSIM_API_TOKEN:?set SWABSIM_API_TOKEN in .env (see .env.example)}
      SWABSIM_CORS_ORIGINS: ${SWABSIM_CORS_ORIGINS:-}
      SWABSIM_MAX_UPLOAD_BYTES: ${SWABSIM_MAX_UPLOAD_BYTES:-67108864}
    volumes:
      - swabsim-data:/data
    ports:
      - "${PUBLISH_ADDRESS:-127.0.0.1}:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
      dask-scheduler:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/health', timeout=4)"
      interval: 10s
      timeout: 5s
      retries: 10
      start_period: 60s

  viewer:
    <<: *swabsim-image
    command: ["python", "-m", "swabsim_viewer", "--api", "http://api:8000", "--host", "0.0.0.0", "--port", "8080"]
    environment:
      <<: *logging
      SWABSIM_API_URL: http://api:8000
      SWABSIM_API_TOKEN: ${SWABSIM_API_TOKEN:?set SWABSIM_API_TOKEN in .env (see .env.example)}
    ports:
      - "${PUBLISH_ADDRESS:-127.0.0.1}:8080:8080"
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/', timeout=4)"
      interval: 10s
      timeout: 5s
      retries: 10
      start_period: 30s

volumes:
  swabsim-data:
  swabsim-pgdata:
