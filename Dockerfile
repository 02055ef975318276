# The crossview image: server and worker (docker-compose.yml; docs/service.md "The compose stack").
#
#   docker build -t crossview .                                   # CPU torch, server + worker
#   docker build -t crossview:cuda --build-arg TORCH_INDEX=https://pypi.org/simple .
#   docker build -t crossview-worker --target worker --build-arg EXTRAS= .   # no web stack
#
# Layers run from what changes least to what changes most, so a code change rebuilds only the
# last one: system libraries, torch, the other dependencies (read from pyproject.toml), then the
# code, installed as a wheel (not editable) with --no-deps. These are the steps
# tests/deploy/test_wheel.py runs without docker; tests/deploy/test_layout.py holds this file
# to them (every folder the wheel needs is copied, dependencies before code, torch as pinned).
FROM python:3.11-slim AS base
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home crossview && mkdir -p /data /shared /cache && chown crossview /data /shared /cache
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1
WORKDIR /app

FROM base AS deps
# torch as pyproject.toml pins it, from TORCH_INDEX: the CPU build by default. For GPUs,
# TORCH_INDEX=https://pypi.org/simple: PyPI's torch 2.13.0 Linux x86_64 wheel is the CUDA 13.0
# build (its metadata requires cuda-toolkit 13.0.3; NVIDIA driver 580 or newer; checked
# 2026-12-20). A different TORCH_VERSION must change the pin in pyproject.toml too
# (tests/deploy/test_layout.py compares them).
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG TORCH_VERSION=2.13.0
RUN pip install --index-url "${TORCH_INDEX}" "torch==${TORCH_VERSION}"
# The other dependencies: the base list and the EXTRAS' (server: the web and database stack,
# postgres: its driver; empty for a worker-only image), without the code, so that only a
# change of pyproject.toml reinstalls them (the installed torch satisfies its pin and stays).
ARG EXTRAS=server,postgres
COPY pyproject.toml ./
RUN python -c "import sys, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; extras = [e for e in sys.argv[1].split(',') if e]; wanted = p['dependencies'] + [d for e in extras for d in p['optional-dependencies'][e]]; print('\n'.join(d for d in wanted if not d.startswith('crossview')))" "${EXTRAS}" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt

FROM deps AS app
# The code: what the wheel is built from (pyproject.toml's package-dir: server/, worker/,
# migrations/ and web/ install inside the crossview package).
COPY README.md ./
COPY crossview crossview
COPY server server
COPY worker worker
COPY migrations migrations
COPY web web
RUN pip install --no-deps . && rm -rf /app/build /app/*.egg-info
USER crossview
WORKDIR /home/crossview

# A worker (`--target worker`): no port, no health URL. It reads CROSSVIEW_SERVER,
# CROSSVIEW_WORKER_TOKEN(_FILE) and CROSSVIEW_WORKER_CACHE, or the flags compose gives it.
FROM app AS worker
ENV CROSSVIEW_WORKER_CACHE=/cache
CMD ["crossview", "worker"]

# The server, the default target (the last stage). Healthy once /api/health answers, which is
# after the migrations ran.
FROM app AS server
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]
CMD ["crossview", "serve", "--host", "0.0.0.0", "--port", "8000"]
