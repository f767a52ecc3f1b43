"""The controller process: databases, a retriever, the batched controller, its 30 Hz clock
and the gRPC server (with health and reflection), plus Prometheus metrics.

Start-up order: load the databases (search path), connect to the retriever service (or
build an in-process one), add what the retriever's store holds (when one is set), build the
controller, load the checkpoint or the newest published policy if there is one, start the
clock, listen; health turns SERVING once all of that is done. Then the store and the policy
registry are followed while the controller runs. SIGTERM or SIGINT:
health turns NOT_SERVING, no new sessions, the clock stops, every stream ends with OK,
then the server stops.

With ``SIM_PROCESS`` the databases, the retriever, the store follower and the controller
are built and stepped in a simulation process of their own (``racon.serving.sim_process``),
and this process keeps the clock, the sessions and gRPC.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field

import torch

from racon.api.controller_convert import SERVICE_NAME
from racon.api.controller_service import ControllerService
from racon.api.v1 import controller_pb2_grpc
from racon.database import registry
from racon.database.clipdb import DatabaseError
from racon.retrieval.store import open_store
from racon.runtime.gc_pauses import GcPauseRecorder, freeze_survivors
from racon.runtime.grpc_server import (
    GrpcServer,
    ThreadedProcess,
    serve_until_signal,
    start_grpc_server,
)
from racon.serving.controller import Controller, ControllerConfig
from racon.serving.databases import DatabaseFollower
from racon.serving.hub import ControllerHub, file_stamp
from racon.serving.metrics import ControllerMetrics
from racon.serving.published import PolicyFeed
from racon.serving.settings import ControllerSettings
from racon.serving.sim_process import ProcessController

log = logging.getLogger(__name__)


def connect_retriever(settings: ControllerSettings, databases: dict):
    """The retriever service at ``retriever_address``, or an in-process LocalRetriever."""
    if settings.retriever_address:
        from racon.api.client import GrpcRetriever

        remote = GrpcRetriever(settings.retriever_address, timeout_s=settings.retriever_timeout_s)
        remote.wait_ready(timeout_s=30.0)
        served = {d["name"] for d in remote.databases()}
        missing = [n for n in databases if n not in served]
        if missing:
            log.warning(
                "the retriever at %s does not serve %s: not offered to clients",
                settings.retriever_address,
                ", ".join(missing),
            )
            for name in missing:
                databases.pop(name)
        return remote, settings.retriever_address
    from racon.retrieval.retriever import local_retriever

    return local_retriever(databases), "in-process"


def load_databases(names: list[str]) -> dict:
    out = {}
    for name in names:
        try:
            out[name] = registry.load(name)
        except DatabaseError as exc:
            log.warning("database %s not served: %s", name, exc)
    if not out:
        raise DatabaseError(f"none of the databases {', '.join(names)} could be loaded")
    return out


@dataclass
class Simulation:
    """What steps the characters: the controller, its retriever and the store follower."""

    controller: Controller
    retriever: object
    retriever_description: str
    follower: DatabaseFollower | None

    def close(self) -> None:
        if self.follower is not None:
            self.follower.stop()
        self.controller.close_all()
        close = getattr(self.retriever, "close", None)
        if close is not None:
            close()


def build_simulation(s: ControllerSettings) -> Simulation:
    """The databases (search path, then what the store holds beyond them), the retriever,
    the controller, and the store followed from here on. Blocking: it runs off the event
    loop, or in the simulation process (``SIM_PROCESS``)."""
    torch.set_num_threads(s.torch_threads)
    databases = load_databases(s.databases)
    retriever, description = connect_retriever(s, databases)
    follower = None
    if s.redis_url or s.store_dir:
        prefix = {"prefix": s.redis_prefix} if s.redis_url else {}
        store = open_store(s.redis_url, s.store_dir, **prefix)
        log.info("following the database store: %s", store.describe())
        follower = DatabaseFollower(store, retriever, s.registry_poll_s)
        databases.update({db.name: db for db in follower.new_databases(databases)})
    config = ControllerConfig(
        slots=s.slots,
        threads=s.threads,
        max_speed_mps=s.max_speed_mps,
        max_impulse_mps=s.max_impulse_mps,
        seed=s.seed,
    )
    controller = Controller(databases, retriever, config)
    if follower is not None:
        follower.start(controller)
    return Simulation(controller, retriever, description, follower)


@dataclass
class ControllerProcess:
    settings: ControllerSettings
    metrics: ControllerMetrics = field(default_factory=ControllerMetrics)
    controller: Controller | ProcessController | None = None
    hub: ControllerHub | None = None
    grpc: GrpcServer | None = None
    port: int = 0
    metrics_port: int = 0
    retriever_description: str = ""
    feed: PolicyFeed | None = None
    _simulation: Simulation | None = None
    _http: object = None
    _gc_pauses: GcPauseRecorder | None = None
    _failure_watch: asyncio.Task | None = None

    async def start(self) -> ControllerProcess:
        s = self.settings
        if s.sim_process:
            self.controller = await asyncio.to_thread(ProcessController, s, build_simulation)
            self.retriever_description = self.controller.retriever_description
        else:
            self._simulation = await asyncio.to_thread(build_simulation, s)
            self.controller = self._simulation.controller
            self.retriever_description = self._simulation.retriever_description
        self._gc_pauses = GcPauseRecorder()
        self.hub = ControllerHub(
            self.controller,
            self.metrics,
            s.first_goal_timeout_s,
            step_lead=s.step_lead,
            gc_pauses=self._gc_pauses,
        )
        if s.checkpoint is not None:
            # Stamped before loading: a file replaced during the load is loaded again.
            served = file_stamp(s.checkpoint)
            if served is not None:
                try:
                    await self.hub.load_policy(s.checkpoint)
                except Exception:  # logged; kinematic until one loads
                    served = None
            if s.checkpoint_poll_s > 0:
                self.hub.watch_checkpoint(s.checkpoint, s.checkpoint_poll_s, served)
        if s.policy_run:
            self.feed = await asyncio.to_thread(
                PolicyFeed, s.redis_url, s.policy_run, s.policy_prefix
            )
            await self.hub.follow_published(self.feed, s.registry_poll_s)
        service = ControllerService(self.hub, self.retriever_description)
        self.grpc = await start_grpc_server(
            [(controller_pb2_grpc.add_ControllerServiceServicer_to_server, service)],
            [SERVICE_NAME],
            s.host,
            s.port,
        )
        self.port = self.grpc.port
        if s.metrics_port is not None:
            from prometheus_client import start_http_server

            self._http, _ = start_http_server(
                s.metrics_port, s.host, registry=self.metrics.registry
            )
            self.metrics_port = self._http.server_address[1]
        if s.gc_freeze:
            frozen = freeze_survivors()
            log.info("froze %d objects that start-up left alive", frozen)
        # From here on: the pauses of serving, not the collections of start-up.
        self._gc_pauses.install()
        await self.hub.start()
        await self.grpc.set_serving(True)
        self._failure_watch = asyncio.create_task(self._not_serving_on_failure())
        log.info(
            "controller serving %s (%s mode, %d slots, retriever %s, simulation %s): "
            "gRPC %s:%d, metrics %s",
            ", ".join(self.controller.database_names),
            self.controller.mode,
            s.slots,
            self.retriever_description,
            "in its own process" if s.sim_process else "in this process",
            s.host,
            self.port,
            f"http://{s.host}:{self.metrics_port}/metrics" if self._http else "off",
        )
        return self

    async def _not_serving_on_failure(self) -> str:
        """Health turns NOT_SERVING as soon as the characters can no longer be stepped."""
        await self.hub.failed.wait()
        await self.grpc.set_serving(False)
        return self.hub.failure

    async def stop(self) -> None:
        if self._failure_watch is not None:
            self._failure_watch.cancel()
        if self.grpc is not None:
            await self.grpc.set_serving(False)
        if self.hub is not None:
            await self.hub.stop()  # streams end with OK here
        if self.feed is not None:
            self.feed.close()
        if self.grpc is not None:
            await self.grpc.stop()
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()
        if self._gc_pauses is not None:
            self._gc_pauses.remove()
        if self._simulation is not None:
            await asyncio.to_thread(self._simulation.close)
        elif self.controller is not None:
            await asyncio.to_thread(self.controller.close_all)

    async def serve_forever(self) -> None:
        # A lost simulation process ends the server with exit code 1 (after NOT_SERVING and
        # the streams' UNAVAILABLE), so that its supervisor starts a new one.
        await serve_until_signal(
            self, log, "stopping: NOT_SERVING, ending streams", failed=self._failed
        )

    async def _failed(self) -> str:
        return await asyncio.shield(self._failure_watch)


class ThreadedController(ThreadedProcess[ControllerProcess]):
    """A controller process on a private event loop in a background thread (tests, benchmarks)."""

    def __init__(self, settings: ControllerSettings):
        self.settings = settings
        super().__init__(ControllerProcess(settings))
