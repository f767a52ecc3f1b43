# The RACon motion service in containers (docs/deploy.md):
#
#   docker compose up -d                          # redis, retriever, controller, viewer
#                                                 # (the viewer: http://127.0.0.1:8090/)
#   docker compose up -d --scale controller=3     # more controllers (host ports 50052-50061)
#   docker compose --profile train up -d --scale worker=4   # + trainer and rollout workers
#
# Settings are the services' own RACON_* environment variables (src/racon/*/settings.py);
# tests/test_deploy.py checks every name, port and command here against that code.
# Variables read from the shell or an .env file: RACON_CHECKPOINTS (what is mounted at
# /var/lib/racon/runs: the named volume `checkpoints`, or a folder such as ./runs),
# RACON_CHECKPOINT (the checkpoint the controller serves instead of the shipped model, e.g.
# /var/lib/racon/runs/racon/last.safetensors, what the trainer writes),
# RACON_RETRIEVER_ADMIN_TOKEN, RACON_PRELOAD (databases the retriever stores at start),
# RACON_POLICY_RUN (the training run whose published policy versions the controller serves:
# `racon`, the name of the train profile's config; empty: none).
name: racon

x-racon: &racon
  init: true
  restart: unless-stopped
  stop_signal: SIGTERM

services:
  redis:
    # The shared registry (databases, policy versions). Append-only with an fsync at every
    # write: registrations are rare and must survive a crash; the file lives in redis-data.
    image: redis:7.2.5-alpine@sha256:6aaf3f5e6bc8a592fbfe2cccf19eb36d27c39d12dab4f4b01556b7449e7b1f44
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "always", "--save", ""]
    restart: unless-stopped
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 10
      start_period: 5s

  retriever:
    <<: *racon
    build:
      context: .
      dockerfile: services/retriever/Dockerfile
    image: racon-retriever:0.1.0
    command: ["racon", "retriever", "serve"]
    environment:
      RACON_RETRIEVER_HOST: 0.0.0.0
      RACON_RETRIEVER_GRPC_PORT: "50051"
      RACON_RETRIEVER_HTTP_PORT: "8080"
      RACON_RETRIEVER_REDIS_URL: redis://redis:6379/0
      RACON_RETRIEVER_REDIS_PREFIX: "racon:"
      # The training databases; the zombie set is plugged in at run time (POST /databases).
      RACON_RETRIEVER_PRELOAD: ${RACON_PRELOAD:-locomotion,cartwheel_landed,cartwheel}
      RACON_RETRIEVER_ADMIN_TOKEN: ${RACON_RETRIEVER_ADMIN_TOKEN:-}
      RACON_RETRIEVER_LOG_LEVEL: INFO
      RACON_DB_PATH: /opt/racon-data/databases:/var/lib/racon/databases
    ports:
      - "50051-50060:50051"
      - "8080-8089:8080"
    volumes:
      - databases:/var/lib/racon/databases
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "racon.cli_deploy", "health", "127.0.0.1:50051",
             "--service", "racon.v1.RetrieverService"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s
    stop_grace_period: 10s

  controller:
    <<: *racon
    build:
      context: .
      dockerfile: services/controller/Dockerfile
    image: racon-controller:0.1.0
    command: ["racon", "controller", "serve"]
    environment:
      RACON_CONTROLLER_HOST: 0.0.0.0
      RACON_CONTROLLER_PORT: "50052"
      RACON_CONTROLLER_METRICS_PORT: "9102"
      # Every retriever replica: compose's DNS gives all their addresses for the name and
      # the controller balances its calls over those that report SERVING.
      RACON_CONTROLLER_RETRIEVER_ADDRESS: dns:///retriever:50051
      RACON_CONTROLLER_DATABASES: locomotion,cartwheel_landed,cartwheel,zombie
      RACON_CONTROLLER_SLOTS: "128"
      RACON_CONTROLLER_THREADS: "2"
      RACON_CONTROLLER_TORCH_THREADS: "1"
      # The trained policy: by default the shipped model, copied into the image from
      # models/racon/ (kinematic, and every frame says so, while that file is absent).
      # Watched: loaded when it appears or changes, as the trainer's file does.
      RACON_CONTROLLER_CHECKPOINT: ${RACON_CHECKPOINT:-/opt/racon-models/racon/last.safetensors}
      RACON_CONTROLLER_CHECKPOINT_POLL_S: "5"
      # The retriever's store (the same Redis URL and prefix): a database POSTed to any
      # retriever joins the running controllers, no restart (docs/controller.md).
      RACON_CONTROLLER_REDIS_URL: redis://redis:6379/0
      RACON_CONTROLLER_REDIS_PREFIX: "racon:"
      # Set to the trainer's run name (`racon`, below) to hot-swap the policy versions it
      # publishes to Redis; empty: only the checkpoint file above.
      RACON_CONTROLLER_POLICY_RUN: ${RACON_POLICY_RUN:-}
      RACON_CONTROLLER_LOG_LEVEL: INFO
      RACON_DB_PATH: /opt/racon-data/databases:/var/lib/racon/databases
    ports:
      - "50052-50061:50052"
    expose:
      - "9102"
    volumes:
      - ${RACON_CHECKPOINTS:-checkpoints}:/var/lib/racon/runs:ro
      - databases:/var/lib/racon/databases:ro
    depends_on:
      retriever:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "racon.cli_deploy", "health", "127.0.0.1:50052",
             "--service", "racon.v1.ControllerService"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 120s
    # SIGTERM: NOT_SERVING at once, streams end with OK, exit in seconds (tested: < 25 s).
    stop_grace_period: 30s

  viewer:
    # The web viewer and its WebSocket gateway: one Drive stream on the controller per open
    # page. Open http://127.0.0.1:8090/ on the host.
    <<: *racon
    build:
      context: .
      dockerfile: services/viewer/Dockerfile
    image: racon-viewer:0.1.0
    command: ["racon", "view"]
    environment:
      RACON_GATEWAY_HOST: 0.0.0.0
      RACON_GATEWAY_PORT: "8090"
      # Compose's DNS gives every controller replica for the name; the gateway's one channel
      # keeps to the first that answers and moves on when it goes away.
      RACON_GATEWAY_CONTROLLER_ADDRESS: controller:50052
      # Any retriever replica: the picker lists databases registered at run time too.
      RACON_GATEWAY_RETRIEVER_URL: http://retriever:8080
      RACON_GATEWAY_LOG_LEVEL: INFO
    ports:
      - "8090:8090"
    depends_on:
      controller:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request as r; r.urlopen('http://127.0.0.1:8090/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s
    # SIGTERM: WebSockets closed (the page reconnects), their streams ended, at most 10 s.
    stop_grace_period: 15s

  trainer:
    <<: *racon
    profiles: ["train"]
    build:
      context: .
      dockerfile: services/trainer/Dockerfile
    image: racon-trainer:0.1.0
    # Publishes every policy version to Redis under the run name `racon` (the config's name):
    # RACON_POLICY_RUN=racon makes the controller serve them as they come.
    command: ["racon", "trainer", "serve", "/opt/racon-data/configs/train/racon.yaml"]
    environment:
      RACON_TRAINER_HOST: 0.0.0.0
      RACON_TRAINER_PORT: "50061"
      RACON_TRAINER_RUN_DIR: /var/lib/racon/runs/racon
      RACON_TRAINER_RESUME: "true"
      RACON_TRAINER_REDIS_URL: redis://redis:6379/0
      RACON_TRAINER_METRICS_PORT: "9103"
      RACON_TRAINER_LOG_LEVEL: INFO
      RACON_DB_PATH: /opt/racon-data/databases:/var/lib/racon/databases
    expose:
      - "50061"
      - "9103"
    volumes:
      - ${RACON_CHECKPOINTS:-checkpoints}:/var/lib/racon/runs
      - databases:/var/lib/racon/databases:ro
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "racon.cli_deploy", "health", "127.0.0.1:50061",
             "--service", "racon.v1.TrainerService"]
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 120s
    # SIGTERM: the update in progress finishes and a checkpoint is written first.
    stop_grace_period: 120s
    restart: on-failure

  worker:
    <<: *racon
    profiles: ["train"]
    build:
      context: .
      dockerfile: services/trainer/Dockerfile
    image: racon-trainer:0.1.0
    command: ["racon", "trainer", "worker"]
    environment:
      RACON_WORKER_TRAINER: trainer:50061
      RACON_WORKER_TORCH_THREADS: "1"
      RACON_WORKER_CONNECT_TIMEOUT_S: "300"
      RACON_WORKER_LOG_LEVEL: INFO
      RACON_DB_PATH: /opt/racon-data/databases:/var/lib/racon/databases
    volumes:
      - databases:/var/lib/racon/databases:ro
    depends_on:
      trainer:
        condition: service_healthy
    healthcheck:
      # Healthy while the trainer lists a worker of this container (name host:pid).
      test: ["CMD", "python", "-m", "racon.cli_deploy", "health", "trainer:50061", "--worker"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 60s
    stop_grace_period: 30s
    # A worker exits 0 when the trainer says STOP; it is not restarted then.
    restart: on-failure

volumes:
  redis-data:
  checkpoints:
  databases:
