# The crossview service on Postgres with scalable workers (docs/service.md, "The compose stack").
#
#   cp .env.example .env && $EDITOR .env             # the Postgres password lives there, not here
#   docker compose up -d --scale worker=4
#   docker compose logs server                       # the first start printed a user token: cv_...
#
# On its first start (a database that never had a token) the server creates a worker token,
# written to the shared volume where the workers read it, and a user token, printed to its log;
# later starts create and print nothing (server/cli/first_start.py). Workers start once the
# server is healthy (GET /api/health). A GPU worker: build with the CUDA wheels of torch
# (CROSSVIEW_TORCH_INDEX=https://pypi.org/simple: PyPI's torch 2.13.0 for Linux x86_64 is the CUDA
# 13.0 build; the Dockerfile says more) and give the worker a GPU
# (the commented `deploy.resources` block); runs whose spec says device "auto" (the default)
# then use it. tests/worker/test_compose.py starts each service below as a real process on loopback.
services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: crossview
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (cp .env.example .env)}
      POSTGRES_DB: crossview
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U crossview -d crossview"]
      interval: 2s
      retries: 30

  server:
    build:
      context: .
      target: server
      args:
        TORCH_INDEX: ${CROSSVIEW_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
    restart: unless-stopped
    command:
      - sh
      - -c
      - >-
        crossview token first-start --worker-token-file /shared/worker-token &&
        exec crossview serve --host 0.0.0.0 --port 8000 --workers 0 --allowed-host server
    environment:
      # No password in the URL: libpq reads PGPASSWORD (any characters, nothing to escape).
      CROSSVIEW_DATABASE_URL: postgresql+psycopg://crossview@postgres:5432/crossview
      PGPASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (cp .env.example .env)}
      CROSSVIEW_DATA_DIR: /data
    volumes:
      - data:/data          # blobs (images, masks, recordings, checkpoints)
      - shared:/shared      # the worker token, for the workers
    ports:
      - "${CROSSVIEW_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=5)"]
      interval: 5s
      timeout: 6s
      start_period: 120s    # migrations on a first start
      retries: 5
    depends_on:
      postgres:
        condition: service_healthy

  worker:
    build:
      context: .
      target: worker  # the image without the server's port and health check
      args:
        TORCH_INDEX: ${CROSSVIEW_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
    restart: unless-stopped
    command: ["crossview", "worker", "--server", "http://server:8000", "--token-file", "/shared/worker-token",
              "--cache-dir", "/cache"]
    environment:
      CROSSVIEW_WORKER_THREADS: ${CROSSVIEW_WORKER_THREADS:-1}
      # A spec's `init` file or `backbone_weights` is read only from these folders
      # (docs/security/worker-files.md; `init: run:ID` needs no file). The workers mount the
      # weights volume read-only: fill it from outside, or make it a bind mount of a host folder.
      CROSSVIEW_WORKER_WEIGHTS_DIRS: /weights
    volumes:
      - shared:/shared:ro
      - cache:/cache        # blobs and rig folders, shared by the replicas
      - weights:/weights:ro # checkpoints and backbone weights a spec may name (never downloaded)
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: 2
      # resources:
      #   reservations:
      #     devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]

volumes:
  pgdata:
  data:
  shared:
  cache:
  weights:
