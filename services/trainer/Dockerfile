# syntax=docker/dockerfile:1
# The trainer (`racon trainer serve`, gRPC on 50061) and its rollout workers
# (`racon trainer worker`): one image, two commands.
# Build from the repository root (not built on the project's machines, which have no Docker
# engine; tests/test_deploy.py checks this file offline):
#   docker build -f services/trainer/Dockerfile -t racon-trainer:0.1.0 .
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
# build carries CUDA (several GB) that training on CPU does not use. constraints.txt pins
# the same version, so the install below keeps this one.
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
COPY data/databases /opt/racon-data/databases
COPY configs /opt/racon-data/configs
ENV PATH=/opt/racon/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/var/lib/racon \
    RACON_DB_PATH=/opt/racon-data/databases:/var/lib/racon/databases \
    RACON_TRAINER_HOST=0.0.0.0 \
    RACON_TRAINER_PORT=50061 \
    RACON_TRAINER_RUN_DIR=/var/lib/racon/runs/racon \
    RACON_TRAINER_RESUME=true
USER 10001:10001
WORKDIR /var/lib/racon
EXPOSE 50061
# grpc.health.v1 of the trainer: SERVING once the learner is built. A worker container
# overrides this check (compose, k8s): `... health TRAINER --worker`, true while the
# trainer lists a worker of that container's host name.
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 \
  CMD python -m racon.cli_deploy health "127.0.0.1:${RACON_TRAINER_PORT}" --service racon.v1.TrainerService || exit 1
STOPSIGNAL SIGTERM
CMD ["racon", "trainer", "serve", "/opt/racon-data/configs/train/racon.yaml"]
