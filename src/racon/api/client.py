"""gRPC clients of the racon services. ``GrpcRetriever`` implements the Retriever protocol
(``racon.retrieval.retriever``) and raises the same exceptions as the local retriever."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import numpy as np

from racon.api import convert
from racon.api.v1 import retriever_pb2 as pb
from racon.api.v1 import retriever_pb2_grpc as pb_grpc
from racon.database.features import LOCOMOTION_V1
from racon.retrieval import retriever as lib
from racon.runtime.grpc_client import BlockingClient
from racon.runtime.grpc_errors import ServiceErrors
from racon.runtime.grpc_options import (
    DEFAULT_DEADLINE_S,
    WATCH_DEADLINE_S,
    balanced_channel_options,
    balanced_target,
)

SERVICE = pb.DESCRIPTOR.services_by_name["RetrieverService"].full_name


class RetrieverUnavailable(ConnectionError):
    """The retriever could not answer (unreachable, deadline exceeded, internal error)."""


ERRORS = ServiceErrors(
    service="retriever",
    by_name={
        cls.__name__: cls
        for cls in (lib.UnknownDatabase, lib.LayoutMismatch, lib.BadQuery, lib.RetrievalError)
    },
    not_found=lib.UnknownDatabase,
    invalid_argument=lib.BadQuery,
    unavailable=RetrieverUnavailable,
)


class GrpcRetriever(BlockingClient):
    """A remote retriever; every call carries a deadline (``timeout_s``).

    ``target`` may name several replicas (``"10.0.0.5:50051,10.0.0.6:50051"``) or a name
    with several addresses (``dns:///retriever:50051``): calls are spread over the replicas
    that report SERVING, and a call whose replica dies under it is retried on another
    (``racon.runtime.grpc_options.balanced_channel_options``)."""

    def __init__(self, target: str, timeout_s: float = DEFAULT_DEADLINE_S):
        channel = grpc.insecure_channel(
            balanced_target(target), options=balanced_channel_options(SERVICE, SERVICE)
        )
        super().__init__(target, channel, timeout_s, ERRORS)
        self._stub = pb_grpc.RetrieverServiceStub(channel)

    def retrieve(
        self,
        database: str,
        queries: np.ndarray,
        weights: np.ndarray | None = None,
        k: int = 1,
        layout: str = LOCOMOTION_V1.name,
    ) -> lib.Retrieval:
        q = np.asarray(queries, dtype=np.float32)
        w = None if weights is None else np.asarray(weights, dtype=np.float32)
        one_row = q.ndim == 1 or (q.ndim == 2 and q.shape[0] == 1)
        if one_row and (w is None or w.size == q.size):  # Retrieve; anything else is a batch
            request = convert.retrieve_request(database, q, w, k, layout)
            return convert.retrieval_from_response(self._call(self._stub.Retrieve, request))
        request = convert.batch_request(database, q, w, k, layout)
        return convert.retrieval_from_batch(self._call(self._stub.RetrieveBatch, request))

    def retrieve_frames(
        self,
        database: str,
        query: np.ndarray,
        weights: np.ndarray | None = None,
        k: int = 1,
        layout: str = LOCOMOTION_V1.name,
    ) -> tuple[lib.Retrieval, np.ndarray, np.ndarray]:
        """One query; also the clips' qpos (k, F, 35) and qvel (k, F, 34), as stored."""
        request = convert.retrieve_request(database, query, weights, k, layout, True)
        resp = self._call(self._stub.Retrieve, request)
        qpos, qvel = convert.frames_from_proto(resp.clips)
        return convert.retrieval_from_response(resp), qpos, qvel

    def databases(self) -> list[dict]:
        resp = self._call(self._stub.ListDatabases, pb.ListDatabasesRequest())
        return [convert.info_from_proto(d) for d in resp.databases]

    def database(self, name: str) -> dict:
        resp = self._call(self._stub.GetDatabase, pb.GetDatabaseRequest(name=name))
        return convert.info_from_proto(resp.database)

    def watch(
        self, include_existing: bool = True, timeout_s: float = WATCH_DEADLINE_S
    ) -> Iterator[lib.DatabaseEvent]:
        """Database changes as they happen on the server (cancel by closing the iterator)."""
        stream = self._stub.WatchDatabases(
            pb.WatchDatabasesRequest(include_existing=include_existing), timeout=timeout_s
        )
        try:
            for msg in stream:
                info = convert.info_from_proto(msg.database) if msg.HasField("database") else None
                yield lib.DatabaseEvent(
                    convert.EVENT_NAMES.get(msg.kind, "unspecified"), msg.name, msg.version, info
                )
        except grpc.RpcError as err:
            if err.code() != grpc.StatusCode.CANCELLED:
                raise self.errors.translate(err) from None
        finally:
            stream.cancel()
