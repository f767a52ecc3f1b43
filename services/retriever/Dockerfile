# syntax=docker/dockerfile:1
# The retriever: gRPC queries on 50051, REST registration and /metrics on 8080.
# Build from the repository root (not built on the project's machines, which have no Docker
# engine; tests/test_deploy.py checks this file offline):
#   docker build -f services/retriever/Dockerfile -t racon-retriever:0.1.0 .
#
# Base image: the official python 3.11.11 slim image on Debian bookworm, pinned by tag and by
# the index digest other public projects pin for that tag (taken from them, not pulled
# here); change both together. The build stage has a C++ compiler (hnswlib ships as a
# source package); the runtime stage gets only the finished virtual environment.
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm@sha256:081075da77b2b55c23c088251026fb69a7b2bf92471e491ff5fd75c192fd38e5

FROM ${PYTHON_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/racon/bin:$PATH
RUN python -m venv /opt/racon
WORKDIR /src
COPY pyproject.toml constraints.txt README.md ./
COPY src ./src
# The retriever needs no torch: only the base package and the service extras.
RUN pip install -c constraints.txt '.[services]'

FROM ${PYTHON_IMAGE} AS runtime
RUN groupadd --system --gid 10001 racon \
 && useradd --system --uid 10001 --gid racon --home-dir /var/lib/racon --shell /usr/sbin/nologin racon \
 && mkdir -p /var/lib/racon/store /var/lib/racon/databases \
 && chown -R 10001:10001 /var/lib/racon
COPY --from=build /opt/racon /opt/racon
# The committed default databases (locomotion, cartwheel, zombie), read only.
COPY data/databases /opt/racon-data/databases
ENV PATH=/opt/racon/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/var/lib/racon \
    RACON_DB_PATH=/opt/racon-data/databases:/var/lib/racon/databases \
    RACON_RETRIEVER_HOST=0.0.0.0 \
    RACON_RETRIEVER_GRPC_PORT=50051 \
    RACON_RETRIEVER_HTTP_PORT=8080 \
    RACON_RETRIEVER_STORE_DIR=/var/lib/racon/store
USER 10001:10001
WORKDIR /var/lib/racon
EXPOSE 50051 8080
# grpc.health.v1: SERVING once the store is synced and every index is built.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD python -m racon.cli_deploy health "127.0.0.1:${RACON_RETRIEVER_GRPC_PORT}" --service racon.v1.RetrieverService || exit 1
STOPSIGNAL SIGTERM
CMD ["racon", "retriever", "serve"]
