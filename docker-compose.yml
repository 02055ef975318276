# The crossview service on Postgres with scalable workers (docs/service.md, "The compose stack").
#
#   docker compose up -d --scale worker=4
#   docker compose exec server crossview token create alice --role user   # a token for people
#
# The server creates a worker token on its first start and writes it to the shared volume,
# where the workers read it. A GPU worker: build with the CUDA wheels of torch
# (CROSSVIEW_TORCH_INDEX=https://download.pytorch.org/whl/cu121) and give the worker a GPU
# (the commented `deploy` block); runs whose spec says device "auto" (the default) then use it.
# tests/worker/test_compose.py starts each service below as a real process on loopback.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: crossview
      POSTGRES_PASSWORD: crossview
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
      args:
        TORCH_INDEX: ${CROSSVIEW_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
    command:
      - sh
      - -c
      - >-
        test -s /shared/worker-token ||
        crossview token create compose-workers --role worker > /shared/worker-token;
        exec crossview serve --host 0.0.0.0 --port 8000 --workers 0 --allowed-host server
    environment:
      CROSSVIEW_DATABASE_URL: postgresql+psycopg://crossview:crossview@postgres:5432/crossview
      CROSSVIEW_DATA_DIR: /data
    volumes:
      - data:/data
      - shared:/shared
    ports:
      - "8000:8000"
    depends_on:
      postgres:
        condition: service_healthy

  worker:
    build:
      context: .
      args:
        TORCH_INDEX: ${CROSSVIEW_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
    command: ["crossview", "worker", "--server", "http://server:8000", "--token-file", "/shared/worker-token",
              "--cache-dir", "/cache"]
    environment:
      CROSSVIEW_WORKER_THREADS: ${CROSSVIEW_WORKER_THREADS:-1}
    volumes:
      - shared:/shared:ro
      - cache:/cache
    depends_on:
      - server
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
