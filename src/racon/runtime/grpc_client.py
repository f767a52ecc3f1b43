"""What racon's blocking gRPC clients share: one channel, a deadline on every call, and
failures raised as the service's own exceptions (``racon.runtime.grpc_errors``)."""

from __future__ import annotations

from typing import Self

import grpc

from racon.runtime.grpc_errors import ServiceErrors


class BlockingClient:
    def __init__(
        self, target: str, channel: grpc.Channel, timeout_s: float, errors: ServiceErrors
    ) -> None:
        self.target = target
        self.timeout_s = timeout_s
        self.errors = errors
        self._channel = channel

    def _call(self, method, request, timeout_s: float | None = None):
        try:
            return method(request, timeout=timeout_s or self.timeout_s)
        except grpc.RpcError as err:
            raise self.errors.translate(err) from None

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout_s)
        except grpc.FutureTimeoutError as exc:
            raise self.errors.unavailable(f"no {self.errors.service} at {self.target}") from exc

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
