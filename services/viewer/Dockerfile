# syntax=docker/dockerfile:1
# The web viewer: the three.js page and its WebSocket gateway to the controller
# (`racon view`), HTTP and WebSocket on 8090.
# Build from the repository root (not built on the project's machines, which have no Docker
# engine; tests/test_deploy.py checks this file offline):
#   docker build -f services/viewer/Dockerfile -t racon-viewer:0.1.0 .
# BuildKit takes the build context's filter from Dockerfile.dockerignore beside this file
# instead of the root .dockerignore, which leaves clients/ out of the other images.
#
# Base images: the official node 20.18.1 and python 3.11.11 slim images on Debian bookworm,
# pinned by tag and by the index digest other public projects pin for that tag (taken from
# them, not pulled here); change both together.
ARG NODE_IMAGE=node:20.18.1-bookworm-slim@sha256:b2c8e0eb8a6aeeae33b2711f8f516003e27ee45804e270468d937b3214f2f0cc
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm@sha256:081075da77b2b55c23c088251026fb69a7b2bf92471e491ff5fd75c192fd38e5

# The bundle, as `make web` builds it: `npm ci` installs exactly the committed lockfile,
# esbuild bundles the viewer and three.js into dist/. Node stays in this stage.
FROM ${NODE_IMAGE} AS web
WORKDIR /src/clients/web
COPY clients/web/package.json clients/web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY clients/web/build.mjs clients/web/tsconfig.json ./
COPY clients/web/src ./src
RUN npm run build

FROM ${PYTHON_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/racon/bin:$PATH
RUN python -m venv /opt/racon
# The gateway runs no policy and imports nothing of torch (a test checks), so the image
# holds the services' dependencies only.
WORKDIR /src
COPY pyproject.toml constraints.txt README.md ./
COPY src ./src
RUN pip install -c constraints.txt '.[services]'

FROM ${PYTHON_IMAGE} AS runtime
RUN groupadd --system --gid 10001 racon \
 && useradd --system --uid 10001 --gid racon --home-dir /var/lib/racon --shell /usr/sbin/nologin racon \
 && mkdir -p /var/lib/racon \
 && chown 10001:10001 /var/lib/racon
COPY --from=build /opt/racon /opt/racon
COPY --from=web /src/clients/web/dist /opt/racon-web
ENV PATH=/opt/racon/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/var/lib/racon \
    RACON_GATEWAY_HOST=0.0.0.0 \
    RACON_GATEWAY_PORT=8090 \
    RACON_GATEWAY_WEB_DIR=/opt/racon-web
USER 10001:10001
WORKDIR /var/lib/racon
EXPOSE 8090
# GET /healthz answers once the gateway listens, whether or not the controller is up yet:
# the page then says the controller is unreachable and its WebSocket retries.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD python -c "import urllib.request as r; r.urlopen('http://127.0.0.1:${RACON_GATEWAY_PORT}/healthz', timeout=3)" || exit 1
# SIGTERM: the gateway stops listening, closes its WebSockets (the page reconnects) and
# ends their Drive streams, waiting at most 10 s for them.
STOPSIGNAL SIGTERM
CMD ["racon", "view"]
