"""An asyncio client of racon.v1.ControllerService; every call carries a deadline.

    async with ControllerClient("127.0.0.1:50052") as client:   # or "HOST1:P,HOST2:P"
        async for response in client.drive(requests):   # requests: an async iterator
            ...

``drive`` returns the gRPC call: iterate it for DriveResponse messages, ``cancel()`` it to
leave. ``goal_request`` (re-exported) builds the DriveRequest messages.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from racon.api.controller_convert import SERVICE_NAME, goal_request
from racon.api.v1 import controller_pb2 as pb
from racon.api.v1 import controller_pb2_grpc as pb_grpc
from racon.runtime.grpc_options import (
    DEFAULT_DEADLINE_S,
    WATCH_DEADLINE_S,
    balanced_channel_options,
    balanced_target,
    channel_options,
)

__all__ = ["ControllerClient", "goal_request", "wait_healthy"]

LOAD_DEADLINE_S = 60.0  # loading a checkpoint reads and checks every tensor


class ControllerClient:
    def __init__(self, target: str, timeout_s: float = DEFAULT_DEADLINE_S) -> None:
        self.target = target
        self.timeout_s = timeout_s
        self._channel: grpc.aio.Channel | None = None
        self._stub: pb_grpc.ControllerServiceStub | None = None

    async def __aenter__(self) -> ControllerClient:
        # Several controllers behind one target (a list, or a name with several addresses):
        # each new stream goes to the next one that reports SERVING, so a draining
        # controller gets no new players. Streams are not retried: they hold a session.
        self._channel = grpc.aio.insecure_channel(
            balanced_target(self.target), options=balanced_channel_options(SERVICE_NAME)
        )
        self._stub = pb_grpc.ControllerServiceStub(self._channel)
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        if self._channel is not None:
            await self._channel.close()
            self._channel = None

    def drive(
        self, requests: AsyncIterator[pb.DriveRequest], timeout_s: float = WATCH_DEADLINE_S
    ) -> grpc.aio.StreamStreamCall:
        return self._stub.Drive(requests, timeout=timeout_s)

    async def status(self) -> pb.GetControllerStatusResponse:
        return await self._stub.GetControllerStatus(
            pb.GetControllerStatusRequest(), timeout=self.timeout_s
        )

    async def load_policy(self, path: str) -> pb.LoadPolicyResponse:
        return await self._stub.LoadPolicy(
            pb.LoadPolicyRequest(checkpoint_path=str(path)), timeout=LOAD_DEADLINE_S
        )


async def wait_healthy(target: str, timeout_s: float = 60.0, service: str = SERVICE_NAME) -> bool:
    """Poll grpc.health.v1 until ``service`` at ``target`` is SERVING (False on timeout)."""
    deadline = time.monotonic() + timeout_s
    async with grpc.aio.insecure_channel(target, options=channel_options()) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        while time.monotonic() < deadline:
            try:
                resp = await stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=1.0)
                if resp.status == health_pb2.HealthCheckResponse.SERVING:
                    return True
            except grpc.RpcError:
                pass
            await asyncio.sleep(0.2)
    return False
