"""The retriever process: one asyncio loop serving gRPC (queries) and REST (registration).

Start-up order: open the store, store the preload databases that are missing, load every
stored database and build its index (a replica that was down catches up here), start
following the store, then listen; health turns SERVING once all of that is done.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass, field

import uvicorn

from racon.api.rest import RestContext, create_app
from racon.api.retriever_service import RetrieverService
from racon.api.v1 import retriever_pb2, retriever_pb2_grpc
from racon.database import registry
from racon.database.clipdb import DatabaseError
from racon.retrieval.retriever import LocalRetriever
from racon.retrieval.store import DatabaseExists, DatabaseStore, open_store
from racon.retrieval.sync import StoreFollower
from racon.runtime.grpc_server import (
    GrpcServer,
    ThreadedProcess,
    serve_until_signal,
    start_grpc_server,
)
from racon.runtime.metrics import RetrieverMetrics
from racon.runtime.settings import RetrieverSettings

log = logging.getLogger(__name__)
SERVICE_NAME = retriever_pb2.DESCRIPTOR.services_by_name["RetrieverService"].full_name


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handling: the retriever process stops both servers."""

    @contextlib.contextmanager
    def capture_signals(self):
        yield


def preload(store: DatabaseStore, names: list[str]) -> list[str]:
    """Store the named databases from the search path unless the store has them already."""
    stored = []
    present = store.list()
    for name in names:
        if name in present:
            continue
        try:
            store.put(name, registry.load(name))
            stored.append(name)
        except DatabaseExists:
            pass  # another replica stored it first
        except DatabaseError as exc:
            log.warning("preload %s skipped: %s", name, exc)
    return stored


@dataclass
class RetrieverProcess:
    settings: RetrieverSettings
    store: DatabaseStore | None = None
    retriever: LocalRetriever | None = None
    follower: StoreFollower | None = None
    grpc: GrpcServer | None = None
    http: _Uvicorn | None = None
    grpc_port: int = 0
    http_port: int = 0
    metrics: RetrieverMetrics = field(default_factory=RetrieverMetrics)
    _http_task: asyncio.Task | None = field(default=None, repr=False)

    async def start(self) -> RetrieverProcess:
        s = self.settings
        self.store = open_store(s.redis_url, s.store_dir, **(
            {"prefix": s.redis_prefix} if s.redis_url else {}
        ))  # fmt: skip
        log.info("registry: %s", self.store.describe())
        self.retriever = LocalRetriever("hnsw", **s.index_settings())
        self.follower = StoreFollower(self.store, self.retriever, poll_s=s.poll_s)
        self.retriever.add_listener(self._count)
        ctx = RestContext(
            retriever=self.retriever,
            store=self.store,
            follower=self.follower,
            admin_token=s.admin_token.get_secret_value() if s.admin_token else None,
            max_upload_bytes=s.max_upload_bytes,
            max_unpacked_bytes=s.max_unpacked_bytes,
            metrics_registry=self.metrics.registry,
        )
        self.grpc = await start_grpc_server(
            [(retriever_pb2_grpc.add_RetrieverServiceServicer_to_server,
              RetrieverService(self.retriever, self.metrics))],
            [SERVICE_NAME],
            s.host,
            s.grpc_port,
        )  # fmt: skip
        self.grpc_port = self.grpc.port
        config = uvicorn.Config(
            create_app(ctx),
            host=s.host,
            port=s.http_port,
            log_level=s.log_level.lower(),
            access_log=False,
            lifespan="off",
        )
        self.http = _Uvicorn(config)
        self._http_task = asyncio.create_task(self.http.serve())
        while not self.http.started:
            if self._http_task.done():
                self._http_task.result()  # raises why it could not start
                raise OSError(f"cannot serve HTTP on {s.host}:{s.http_port}")
            await asyncio.sleep(0.01)
        self.http_port = self.http.servers[0].sockets[0].getsockname()[1]
        # Catch up with the store before declaring ourselves ready.
        await asyncio.to_thread(preload, self.store, s.preload)
        await asyncio.to_thread(self.follower.sync_once)
        self.follower.start(initial=False)
        ctx.ready = True
        await self.grpc.set_serving(True)
        log.info(
            "retriever serving %s: gRPC %s:%d, HTTP %s:%d",
            ", ".join(self.retriever.names()) or "no databases",
            s.host,
            self.grpc_port,
            s.host,
            self.http_port,
        )
        return self

    def _count(self, event) -> None:
        self.metrics.databases.set(len(self.retriever.names()))
        if event.kind == "registered" and event.info:
            self.metrics.index_build.observe(event.info["index_build_s"])

    async def stop(self) -> None:
        if self.grpc is not None:
            await self.grpc.stop()
        if self.http is not None:
            self.http.should_exit = True
            if self._http_task is not None:
                await self._http_task
        if self.follower is not None:
            await asyncio.to_thread(self.follower.stop)
        if self.store is not None:
            self.store.close()

    async def serve_forever(self) -> None:
        await serve_until_signal(self, log, "stopping")


class ThreadedRetriever(ThreadedProcess[RetrieverProcess]):
    """A retriever process on a private event loop in a background thread (tests, benchmarks)."""

    def __init__(self, settings: RetrieverSettings):
        self.settings = settings
        super().__init__(RetrieverProcess(settings))
