"""A grpc.aio server with what every racon server carries: the shared options, standard
health checking (grpc.health.v1) and server reflection."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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
