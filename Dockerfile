# The crossview image: server and worker (docker-compose.yml). TORCH_INDEX picks torch's wheels:
# the CPU build by default, https://download.pytorch.org/whl/cu121 for a GPU worker.
FROM python:3.11-slim
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY crossview crossview
COPY server server
COPY worker worker
COPY migrations migrations
RUN pip install --no-cache-dir --extra-index-url "${TORCH_INDEX}" . && useradd --create-home crossview \
    && mkdir -p /data /shared /cache && chown crossview /data /shared /cache
USER crossview
EXPOSE 8000
CMD ["crossview", "serve", "--host", "0.0.0.0", "--port", "8000"]
