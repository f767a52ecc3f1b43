"""A grpc.aio server with what every racon server carries: the shared options, standard
health checking (grpc.health.v1) and server reflection; and the two ways a server process
(anything with ``start`` and ``stop`` coroutines) runs: until a signal, or on a thread."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from racon.runtime.grpc_options import GRACE_S, server_options


@dataclass
class GrpcServer:
    server: grpc.aio.Server
    health: health.aio.HealthServicer
    port: int
    services: tuple[str, ...]

    async def set_serving(self, serving: bool = True) -> None:
        status = (
            health_pb2.HealthCheckResponse.SERVING
            if serving
            else health_pb2.HealthCheckResponse.NOT_SERVING
        )
        for name in ("", *self.services):
            await self.health.set(name, status)

    async def stop(self, grace_s: float = GRACE_S) -> None:
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace_s)


async def start_grpc_server(
    register: list[tuple[Callable, object]],
    service_names: list[str],
    host: str = "127.0.0.1",
    port: int = 0,
) -> GrpcServer:
    """Start a server; ``register`` holds (add_XServicer_to_server, servicer) pairs and
    ``service_names`` their full names. Port 0 picks a free port (returned). Health starts
    as NOT_SERVING: call ``set_serving()`` when the service is ready."""
    server = grpc.aio.server(options=server_options())
    for add, servicer in register:
        add(servicer, server)
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    names = (*service_names, health.SERVICE_NAME, reflection.SERVICE_NAME)
    reflection.enable_server_reflection(names, server)
    bound = server.add_insecure_port(f"{host}:{port}")
    if bound == 0:
        raise OSError(f"cannot bind gRPC to {host}:{port}")
    await server.start()
    out = GrpcServer(server, health_servicer, bound, tuple(service_names))
    await out.set_serving(False)
    return out


class ServerProcess(Protocol):
    """What the two runners below need of a process."""

    async def start(self) -> object: ...

    async def stop(self) -> None: ...


async def serve_until_signal(
    process: ServerProcess,
    log: logging.Logger,
    stopping: str,
    started: Callable[[ServerProcess], None] | None = None,
    failed: Callable[[], Awaitable[str]] | None = None,
) -> None:
    """Start ``process`` (then call ``started`` with it) and run it until SIGINT or SIGTERM;
    then log ``stopping`` (on the process's own logger) and stop it. If ``failed`` (awaited
    once the process has started) returns first, its reason is logged, the process stopped,
    and SystemExit(1) raised, so that whatever supervises the server restarts it."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await process.start()
    if started is not None:
        started(process)
    waits = [asyncio.ensure_future(stop.wait())]
    if failed is not None:
        waits.append(asyncio.ensure_future(failed()))
    failure = None
    try:
        done, _ = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        if waits[0] not in done:
            failure = waits[1].result()
    finally:
        for w in waits:
            w.cancel()
        if failure is None:
            log.info(stopping)
        else:
            log.error("stopping, exit code 1: %s", failure)
        await process.stop()
    if failure is not None:
        raise SystemExit(1)


P = TypeVar("P", bound=ServerProcess)


class ThreadedProcess(Generic[P]):
    """A server process on a private event loop in a background thread (tests, benchmarks);
    ``with`` starts it and gives the process, leaving stops it."""

    def __init__(self, process: P):
        self.loop = asyncio.new_event_loop()
        self.process = process
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def call(self, coro, timeout: float = 60.0):
        """Run a coroutine on the server's loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout=timeout)

    def __enter__(self) -> P:
        self._thread.start()
        try:
            self.call(self.process.start(), timeout=120)
        except BaseException:
            self.__exit__()
            raise
        return self.process

    def __exit__(self, *exc) -> None:
        with contextlib.suppress(Exception):
            self.call(self.process.stop(), timeout=30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(timeout=10)
        self.loop.close()
