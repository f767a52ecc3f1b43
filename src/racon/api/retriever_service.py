"""The racon.v1.RetrieverService servicer: decode, call the LocalRetriever, encode.

No retrieval logic lives here; errors of the library become status codes (unknown database:
NOT_FOUND; layout, width, NaN, k: INVALID_ARGUMENT) with the error class in the trailing
metadata key ``racon-error`` so clients can raise the same exception.
"""

from __future__ import annotations

import asyncio
import logging

import grpc

from racon.api import convert
from racon.api.v1 import retriever_pb2 as pb
from racon.api.v1 import retriever_pb2_grpc as pb_grpc
from racon.retrieval.retriever import (
    DatabaseEvent,
    LocalRetriever,
    RetrievalError,
    UnknownDatabase,
)
from racon.runtime.grpc_errors import error_metadata
from racon.runtime.metrics import RetrieverMetrics

log = logging.getLogger(__name__)
BATCH_IN_THREAD = 32  # batches at least this large run off the event loop (hnswlib frees the GIL)


def status_of(exc: RetrievalError) -> grpc.StatusCode:
    return (
        grpc.StatusCode.NOT_FOUND
        if isinstance(exc, UnknownDatabase)
        else (grpc.StatusCode.INVALID_ARGUMENT)
    )


async def _abort(context: grpc.aio.ServicerContext, exc: RetrievalError, status: dict):
    code = status_of(exc)
    status["code"] = code.name
    await context.abort(code, str(exc), trailing_metadata=error_metadata(exc))


class RetrieverService(pb_grpc.RetrieverServiceServicer):
    def __init__(self, retriever: LocalRetriever, metrics: RetrieverMetrics | None = None):
        self.retriever = retriever
        self.metrics = metrics or RetrieverMetrics()

    async def Retrieve(self, request: pb.RetrieveRequest, context) -> pb.RetrieveResponse:
        with self.metrics.call("Retrieve") as status:
            try:
                entry = self.retriever.entry(request.database)
                weights = convert.floats(request.weights) if len(request.weights) else None
                result = self.retriever.retrieve_in(
                    entry,
                    convert.floats(request.query),
                    weights,
                    request.k or 1,
                    convert.layout_name(request.feature_layout),
                )
            except RetrievalError as exc:
                await _abort(context, exc, status)
            self.metrics.queries.inc()
            clips = convert.clip_frames(entry, result.ids[0]) if request.include_frames else None
            return convert.retrieve_response(result, clips)

    async def RetrieveBatch(self, request: pb.RetrieveBatchRequest, context):
        with self.metrics.call("RetrieveBatch") as status:
            try:
                entry = self.retriever.entry(request.database)
                queries, weights = convert.batch_arrays(request, entry.db.layout.width)
                args = (entry, queries, weights, request.k or 1)
                layout = convert.layout_name(request.feature_layout)
                if queries.shape[0] >= BATCH_IN_THREAD:
                    result = await asyncio.to_thread(self.retriever.retrieve_in, *args, layout)
                else:
                    result = self.retriever.retrieve_in(*args, layout)
            except RetrievalError as exc:
                await _abort(context, exc, status)
            self.metrics.queries.inc(queries.shape[0])
            return convert.batch_response(result)

    async def ListDatabases(self, request, context) -> pb.ListDatabasesResponse:
        with self.metrics.call("ListDatabases"):
            return pb.ListDatabasesResponse(
                databases=[convert.database_info(i) for i in self.retriever.databases()]
            )

    async def GetDatabase(self, request: pb.GetDatabaseRequest, context):
        with self.metrics.call("GetDatabase") as status:
            try:
                entry = self.retriever.entry(request.name)
            except RetrievalError as exc:
                await _abort(context, exc, status)
            return pb.GetDatabaseResponse(database=convert.database_info(entry.info()))

    async def WatchDatabases(self, request: pb.WatchDatabasesRequest, context):
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[DatabaseEvent] = asyncio.Queue()

        def on_event(event: DatabaseEvent) -> None:  # called from whichever thread swapped
            loop.call_soon_threadsafe(queue.put_nowait, event)

        remove = self.retriever.add_listener(on_event)
        try:
            if request.include_existing:
                for info in self.retriever.databases():
                    yield convert.database_event(
                        DatabaseEvent("existing", info["name"], info["version"], info)
                    )
            while True:
                yield convert.database_event(await queue.get())
        finally:
            remove()
