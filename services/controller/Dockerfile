# syntax=docker/dockerfile:1
# The controller: gRPC Drive streams on 50052, Prometheus /metrics on 9102.
# Build from the repository root (not built on the project's machines, which have no Docker
# engine; tests/test_deploy.py checks this file offline):
#   docker build -f services/controller/Dockerfile -t racon-controller:0.1.0 .
# BuildKit takes the build context's filter from Dockerfile.dockerignore beside this file
# instead of the root .dockerignore: it lets the shipped model in and nothing else of models/.
#
# Base image: the official python 3.11.11 slim image on Debian bookworm, pinned by tag and by
# the index digest other public projects pin for that tag (taken from them, not pulled
# here); change both together.
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm@sha256:081075da77b2b55c23c088251026fb69a7b2bf92471e491ff5fd75c192fd38e5

FROM ${PYTHON_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/racon/bin:$PATH
RUN python -m venv /opt/racon
# torch 2.13.0, the CPU build, from the PyTorch CPU wheel index: the default index's Linux
# build carries CUDA (several GB) that no racon service uses. constraints.txt pins the same
# version, so the install below keeps this one.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
WORKDIR /src
COPY pyproject.toml constraints.txt README.md ./
COPY src ./src
RUN pip install -c constraints.txt '.[services,train]'

FROM ${PYTHON_IMAGE} AS runtime
RUN groupadd --system --gid 10001 racon \
 && useradd --system --uid 10001 --gid racon --home-dir /var/lib/racon --shell /usr/sbin/nologin racon \
 && mkdir -p /var/lib/racon/runs /var/lib/racon/databases \
 && chown -R 10001:10001 /var/lib/racon
COPY --from=build /opt/racon /opt/racon
# The committed default databases: the controller stitches the clips' frames itself.
COPY data/databases /opt/racon-data/databases
# The shipped trained policy (models/racon/last.safetensors), served by default
# (RACON_CONTROLLER_CHECKPOINT below). Copied last: it changes more often than the rest.
# Built before that file is committed, the folder is empty and the controller plays the
# retrieved references kinematically (it logs "kinematic mode"; frames say KINEMATIC).
COPY models /opt/racon-models
ENV PATH=/opt/racon/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/var/lib/racon \
    RACON_DB_PATH=/opt/racon-data/databases:/var/lib/racon/databases \
    RACON_CONTROLLER_HOST=0.0.0.0 \
    RACON_CONTROLLER_PORT=50052 \
    RACON_CONTROLLER_METRICS_PORT=9102 \
    RACON_CONTROLLER_TORCH_THREADS=1 \
    RACON_CONTROLLER_CHECKPOINT=/opt/racon-models/racon/last.safetensors
USER 10001:10001
WORKDIR /var/lib/racon
EXPOSE 50052 9102
# grpc.health.v1: SERVING once databases, retriever, policy and clock are up; NOT_SERVING
# from the moment SIGTERM arrives (streams then end with OK; the process exits in seconds).
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
  CMD python -m racon.cli_deploy health "127.0.0.1:${RACON_CONTROLLER_PORT}" --service racon.v1.ControllerService || exit 1
STOPSIGNAL SIGTERM
CMD ["racon", "controller", "serve"]
