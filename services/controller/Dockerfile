# The controller: gRPC Drive streams on 50052, Prometheus metrics on 9102. Build from the repo root.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY src ./src
COPY data ./data
# torch from the CPU wheel index (the default index would pull a CUDA build).
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu \
        -c constraints.txt '.[services,train]'
ENV RACON_CONTROLLER_HOST=0.0.0.0 \
    RACON_DB_PATH=/app/data/databases
EXPOSE 50052 9102
HEALTHCHECK --interval=10s --timeout=5s CMD python -c "import asyncio; from racon.api.controller_client import wait_healthy; raise SystemExit(0 if asyncio.run(wait_healthy('127.0.0.1:50052', 3)) else 1)"
CMD ["racon", "controller", "serve"]
