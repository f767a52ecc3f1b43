"""Replicas as local processes (``racon up --retrievers N --controllers N --redis URL``) and
the health probes the containers use (``python -m racon.cli_deploy health``, and
``racon health`` in ``racon.cli_controller``).

``racon up`` itself lives in ``racon.cli_controller``; it builds a :class:`ReplicaPlan` and
runs it with a :class:`ReplicaSet`:

- retriever ``i`` listens on ``retriever_port + i * port_step`` (gRPC) and
  ``retriever_http_port + i * port_step`` (REST); with ``--redis`` every retriever follows
  that registry (under ``redis_prefix``), without it they share one folder store
  (``store_dir``, by default ``~/.cache/racon/retriever``);
- controller ``j`` listens on ``controller_port + j * port_step`` (gRPC) and
  ``metrics_port + j * port_step`` (Prometheus) and is given every retriever as one
  target (``127.0.0.1:50051,127.0.0.1:50151``): its calls are spread over the retrievers
  that report SERVING (``racon.runtime.grpc_options.balanced_channel_options``). It follows
  the retrievers' store (the same Redis URL and prefix, or the same folder), so a database
  registered with ``POST /databases`` on any retriever reaches it without a restart
  (``racon.serving.databases``).

Start order: every retriever, until all report SERVING on ``grpc.health.v1``; then every
controller, likewise. Stop order: controllers first (SIGTERM: they turn NOT_SERVING and
end their streams with OK), then retrievers. A replica that dies is reported and not
restarted; the set goes on while each tier has one replica left.

This module imports nothing heavy at the top, so the container health probe
(``python -m racon.cli_deploy health ...``) starts in about 0.1 s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from racon.database import registry

RETRIEVER_SERVICE = "racon.v1.RetrieverService"
CONTROLLER_SERVICE = "racon.v1.ControllerService"
TRAINER_SERVICE = "racon.v1.TrainerService"
DEFAULT_STOP_S = 25.0  # a controller must be gone this long after SIGTERM (DESIGN, k8s grace)
# The retrievers' default Redis key prefix (RetrieverSettings.redis_prefix; tested equal),
# written out so that this module imports nothing heavy.
DEFAULT_REDIS_PREFIX = "racon:"


class ReplicaError(RuntimeError):
    """A replica did not start, or did not become healthy in time."""


@dataclass(frozen=True)
class ReplicaPlan:
    """What ``racon up`` starts: counts, ports and the settings handed to each replica."""

    retrievers: int = 1
    controllers: int = 1
    redis_url: str | None = None
    redis_prefix: str | None = None  # the retrievers' key prefix (None: DEFAULT_REDIS_PREFIX)
    store_dir: Path | None = None  # without Redis: their folder store (None: the default one)
    databases: str = ",".join(registry.SERVED_DATABASES)
    slots: int = 32
    checkpoint: Path | None = None
    separate_retriever: bool = True  # False: the controller retrieves in process
    host: str = "127.0.0.1"
    retriever_port: int = 50051
    retriever_http_port: int = 8080
    controller_port: int = 50052
    metrics_port: int = 9102
    port_step: int = 100

    def __post_init__(self) -> None:
        if self.controllers < 1:
            raise ReplicaError("--controllers must be at least 1")
        if self.separate_retriever and self.retrievers < 1:
            raise ReplicaError("--retrievers must be at least 1 (or --no-separate-retriever)")
        if not self.separate_retriever and self.retrievers > 1:
            raise ReplicaError("--retrievers N needs separate retrievers")
        if self.port_step < 1 and max(self.retrievers, self.controllers) > 1:
            raise ReplicaError("--port-step must be at least 1 with several replicas")
        ports = [p for i in range(self.retriever_count) for p in self.retriever_ports(i)]
        ports += [p for j in range(self.controllers) for p in self.controller_ports(j)]
        if len(set(ports)) != len(ports):
            raise ReplicaError(f"replica ports collide ({sorted(ports)}): change --port-step")
        if max(ports) > 65535:
            raise ReplicaError("replica ports run past 65535: lower the ports or --port-step")

    @property
    def retriever_count(self) -> int:
        return self.retrievers if self.separate_retriever else 0

    def retriever_ports(self, i: int) -> tuple[int, int]:
        step = i * self.port_step
        return self.retriever_port + step, self.retriever_http_port + step

    def controller_ports(self, j: int) -> tuple[int, int]:
        step = j * self.port_step
        return self.controller_port + step, self.metrics_port + step

    @property
    def retriever_target(self) -> str:
        """Every retriever as one gRPC target (the controllers balance over it)."""
        return ",".join(
            f"{self.host}:{self.retriever_ports(i)[0]}" for i in range(self.retriever_count)
        )

    @property
    def store_folder(self) -> Path | None:
        """The folder store the retrievers share and the controllers follow (no Redis)."""
        if self.redis_url or not self.separate_retriever:
            return None
        if self.store_dir is not None:
            return Path(self.store_dir)
        from racon.database.registry import cache_dir  # the retrievers' own default

        return cache_dir() / "retriever"

    def _store_env(self, role: str) -> dict[str, str]:
        """The store settings of a retriever or a controller: the same for both."""
        prefix = f"RACON_{role.upper()}_"
        if self.redis_url:
            return {
                f"{prefix}REDIS_URL": self.redis_url,
                f"{prefix}REDIS_PREFIX": self.redis_prefix or DEFAULT_REDIS_PREFIX,
            }
        folder = self.store_folder
        return {} if folder is None else {f"{prefix}STORE_DIR": str(folder)}

    def retriever_env(self, i: int) -> dict[str, str]:
        """The RACON_RETRIEVER_* variables of retriever ``i`` (see runtime/settings.py)."""
        grpc_port, http_port = self.retriever_ports(i)
        env = {
            "RACON_RETRIEVER_HOST": self.host,
            "RACON_RETRIEVER_GRPC_PORT": str(grpc_port),
            "RACON_RETRIEVER_HTTP_PORT": str(http_port),
            "RACON_RETRIEVER_PRELOAD": self.databases,
        }
        env.update(self._store_env("retriever"))
        return env

    def controller_env(self, j: int) -> dict[str, str]:
        """The RACON_CONTROLLER_* variables of controller ``j`` (see serving/settings.py)."""
        port, metrics = self.controller_ports(j)
        env = {
            "RACON_CONTROLLER_HOST": self.host,
            "RACON_CONTROLLER_PORT": str(port),
            "RACON_CONTROLLER_METRICS_PORT": str(metrics),
            "RACON_CONTROLLER_DATABASES": self.databases,
            "RACON_CONTROLLER_SLOTS": str(self.slots),
        }
        if self.separate_retriever:
            env["RACON_CONTROLLER_RETRIEVER_ADDRESS"] = self.retriever_target
        # The retrievers' store, followed: what POST /databases adds joins without a restart
        # (with --redis and the in-process retriever, what others register there joins).
        env.update(self._store_env("controller"))
        if self.checkpoint is not None:
            env["RACON_CONTROLLER_CHECKPOINT"] = str(self.checkpoint)
        return env


@dataclass
class Replica:
    role: str  # "retriever" or "controller"
    index: int
    args: list[str]
    env: dict[str, str]
    grpc: str  # host:port
    http: str  # REST base URL (retriever) or /metrics URL (controller)
    service: str  # the grpc.health.v1 service name it reports
    proc: subprocess.Popen | None = None
    healthy_after_s: float | None = None
    reported_exit: bool = False

    @property
    def name(self) -> str:
        return f"{self.role}-{self.index}"

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def describe(self) -> dict:
        out = {
            "name": self.name,
            "pid": self.proc.pid if self.proc else None,
            "grpc": self.grpc,
            "alive": self.alive,
        }
        out["rest" if self.role == "retriever" else "metrics"] = self.http
        if self.role == "controller":
            out["retriever"] = self.env.get("RACON_CONTROLLER_RETRIEVER_ADDRESS", "in-process")
        if self.proc is not None and self.proc.poll() is not None:
            out["exit_code"] = self.proc.returncode
        return out


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    """``racon ARGS`` as a child process of this interpreter (no PATH lookup)."""
    return subprocess.Popen(
        [sys.executable, "-c", "from racon.cli import app; app()", *args], env=env
    )


@dataclass
class ReplicaSet:
    plan: ReplicaPlan
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ))
    spawn: Callable[[list[str], dict[str, str]], subprocess.Popen] = _spawn
    retrievers: list[Replica] = field(default_factory=list)
    controllers: list[Replica] = field(default_factory=list)

    def __post_init__(self) -> None:
        p = self.plan
        for i in range(p.retriever_count):
            grpc_port, http_port = p.retriever_ports(i)
            self.retrievers.append(
                Replica(
                    "retriever", i, ["retriever", "serve"], {**self.env, **p.retriever_env(i)},
                    f"{p.host}:{grpc_port}", f"http://{p.host}:{http_port}", RETRIEVER_SERVICE,
                )
            )  # fmt: skip
        for j in range(p.controllers):
            port, metrics = p.controller_ports(j)
            self.controllers.append(
                Replica(
                    "controller", j, ["controller", "serve"], {**self.env, **p.controller_env(j)},
                    f"{p.host}:{port}", f"http://{p.host}:{metrics}/metrics", CONTROLLER_SERVICE,
                )
            )  # fmt: skip

    @property
    def replicas(self) -> list[Replica]:
        return [*self.retrievers, *self.controllers]

    # --- start ---------------------------------------------------------------------------

    def start(
        self, timeout_s: float = 180.0, on_healthy: Callable[[Replica], None] | None = None
    ) -> ReplicaSet:
        """Retrievers, then controllers; each tier started together and waited for."""
        for tier in (self.retrievers, self.controllers):
            if not tier:
                continue
            t0 = time.monotonic()
            for r in tier:
                r.proc = self.spawn(r.args, r.env)
            asyncio.run(_wait_tier(tier, timeout_s, t0))
            for r in tier:
                if on_healthy is not None:
                    on_healthy(r)
        return self

    # --- run -----------------------------------------------------------------------------

    def status(self) -> dict:
        p = self.plan
        return {
            "pid": os.getpid(),
            "store": "redis" if p.redis_url else ("folder" if p.separate_retriever else "none"),
            "redis": p.redis_url,
            "redis_prefix": (p.redis_prefix or DEFAULT_REDIS_PREFIX) if p.redis_url else None,
            "store_dir": None if p.store_folder is None else str(p.store_folder),
            "retriever_target": p.retriever_target or "in-process",
            "retrievers": [r.describe() for r in self.retrievers],
            "controllers": [c.describe() for c in self.controllers],
        }

    def write_status(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(self.status(), indent=1) + "\n")
        os.replace(tmp, path)

    def exited(self) -> list[Replica]:
        """Replicas that ended since the last call (each reported once)."""
        out = []
        for r in self.replicas:
            if r.proc is not None and r.proc.poll() is not None and not r.reported_exit:
                r.reported_exit = True
                out.append(r)
        return out

    def viable(self) -> bool:
        """Each tier still has a replica running."""
        if not any(c.alive for c in self.controllers):
            return False
        return not self.retrievers or any(r.alive for r in self.retrievers)

    def supervise(
        self,
        should_stop: Callable[[], bool],
        on_exit: Callable[[Replica], None] | None = None,
        poll_s: float = 0.5,
    ) -> None:
        """Until ``should_stop()`` or a tier has no replica left; exits are reported."""
        while not should_stop():
            for r in self.exited():
                if on_exit is not None:
                    on_exit(r)
            if not self.viable():
                return
            time.sleep(poll_s)

    # --- stop ----------------------------------------------------------------------------

    def stop(self, timeout_s: float = DEFAULT_STOP_S) -> None:
        """SIGTERM the controllers, wait, then the retrievers; SIGKILL what outlives it."""
        for tier in (self.controllers, self.retrievers):
            live = [r for r in tier if r.alive]
            for r in live:
                with contextlib.suppress(ProcessLookupError):
                    r.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            for r in live:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                if r.proc.poll() is None:
                    r.proc.kill()
                    r.proc.wait(timeout=10)


async def _wait_tier(tier: list[Replica], timeout_s: float, t0: float) -> None:
    results = await asyncio.gather(
        *(_wait_one(r, timeout_s, t0) for r in tier), return_exceptions=True
    )
    errors = [e for e in results if isinstance(e, BaseException)]
    if errors:
        raise errors[0]


async def _wait_one(r: Replica, timeout_s: float, t0: float) -> None:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    deadline = t0 + timeout_s
    request = health_pb2.HealthCheckRequest(service=r.service)
    async with grpc.aio.insecure_channel(r.grpc) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        while time.monotonic() < deadline:
            if r.proc is None or r.proc.poll() is not None:
                code = None if r.proc is None else r.proc.returncode
                raise ReplicaError(f"{r.name} ({r.grpc}) exited with {code} before it was healthy")
            with contextlib.suppress(grpc.RpcError):
                resp = await stub.Check(request, timeout=1.0)
                if resp.status == health_pb2.HealthCheckResponse.SERVING:
                    r.healthy_after_s = time.monotonic() - t0
                    return
            await asyncio.sleep(0.2)
    raise ReplicaError(f"{r.name} at {r.grpc} did not become healthy within {timeout_s:g} s")


# --- health probes (containers, scripts) ------------------------------------------------------


def probe(target: str, service: str = "", timeout_s: float = 3.0) -> bool:
    """One grpc.health.v1 Check: True when ``service`` at ``target`` is SERVING."""
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    try:
        with grpc.insecure_channel(target) as channel:
            resp = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(service=service), timeout=timeout_s
            )
    except grpc.RpcError:
        return False
    return resp.status == health_pb2.HealthCheckResponse.SERVING


def worker_registered(trainer: str, host: str | None = None, timeout_s: float = 3.0) -> bool:
    """True when the trainer at ``trainer`` lists a worker of this host (name ``host:pid``,
    the worker's default name): the worker is connected and taking part."""
    from racon.distributed.client import TrainerClient
    from racon.distributed.errors import TrainerUnavailable

    host = host or socket.gethostname()
    try:
        with TrainerClient(trainer, timeout_s=timeout_s) as client:
            workers = client.status()["workers"]
    except TrainerUnavailable:
        return False
    return any(w["name"] == host or w["name"].startswith(f"{host}:") for w in workers)


def _probe_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m racon.cli_deploy health",
        description="exit 0 when a racon gRPC server reports SERVING (or, with --worker, when "
        "the trainer lists this host's worker), 1 otherwise",
    )
    parser.add_argument("command", choices=["health"])
    parser.add_argument("target", help="host:port")
    parser.add_argument("--service", default="", help="grpc.health.v1 service name")
    parser.add_argument("--worker", action="store_true", help="target is the trainer")
    parser.add_argument("--timeout-s", type=float, default=3.0)
    args = parser.parse_args(argv)
    if args.worker:
        ok = worker_registered(args.target, timeout_s=args.timeout_s)
    else:
        ok = probe(args.target, args.service, args.timeout_s)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(_probe_main())
