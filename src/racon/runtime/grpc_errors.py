"""Library exceptions across gRPC, the same way for every racon service: the server aborts
with a status code and names the exception's class in the trailing metadata ``racon-error``;
the client raises that class again, or decides by the code where no name came back."""

from __future__ import annotations

from dataclasses import dataclass

import grpc

ERROR_KEY = "racon-error"


def error_metadata(exc: Exception) -> tuple[tuple[str, str], ...]:
    """The trailing metadata of an abort caused by ``exc``."""
    return ((ERROR_KEY, type(exc).__name__),)


@dataclass(frozen=True)
class ServiceErrors:
    """How one service's statuses become exceptions on the client side."""

    service: str  # as messages name it: "retriever", "trainer"
    by_name: dict[str, type[Exception]]  # the exceptions the server names
    not_found: type[Exception]
    invalid_argument: type[Exception]
    unavailable: type[Exception]  # any other status: the service could not answer

    def translate(self, err: grpc.RpcError) -> Exception:
        """The library exception a status stands for, or ``unavailable``."""
        code, details = err.code(), err.details() or ""
        kind = dict(err.trailing_metadata() or ()).get(ERROR_KEY)
        if kind in self.by_name:
            return self.by_name[kind](details)
        if code == grpc.StatusCode.NOT_FOUND:
            return self.not_found(details)
        if code == grpc.StatusCode.INVALID_ARGUMENT:
            return self.invalid_argument(details)
        return self.unavailable(f"{self.service} call failed: {code.name}: {details}")
