"""The plug-in experiment through the services: databases registered with ``POST /databases``
while a retriever and a controller run, then a course driven over gRPC.

:func:`run_plugged` starts the same local processes as ``racon up`` (one retriever, one
controller serving the checkpoint) on a fresh folder store holding nothing but what the
retriever preloads, so a plugged-in database reaches the characters only through the REST
upload, the store and the controller's follower (docs/retriever.md, docs/controller.md).
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from racon.api.controller_client import ControllerClient
from racon.api.rest_client import RestClient, zip_database
from racon.cli_deploy import ReplicaPlan, ReplicaSet
from racon.database import registry
from racon.eval.courses import Course
from racon.eval.remote import RemoteEvalError, drive_course, recording
from racon.eval.run import Recording
from racon.runtime.ports import free_port

SERVED_WITHIN_S = 120.0  # from the upload to the controller serving the database


@dataclass(frozen=True)
class Plugged:
    """How one database was plugged in."""

    name: str
    http_status: int
    served_after_s: float  # from the POST to the controller listing it

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "http_status": self.http_status,
            "served_after_s": round(self.served_after_s, 3),
        }


async def _wait_served(target: str, name: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    async with ControllerClient(target) as client:
        while time.monotonic() < deadline:
            if name in (await client.status()).databases:
                return True
            await asyncio.sleep(0.1)
    return False


def plug_in(rest_url: str, controller: str, name: str) -> Plugged:
    """Upload database ``name`` (from the search path) with POST /databases and wait until
    the controller serves it."""
    upload = zip_database(registry.find(name))
    t0 = time.monotonic()
    reply = RestClient(rest_url).register(name, [(f"{name}.zip", upload)])
    if reply.status >= 300:
        raise RemoteEvalError(f"POST /databases {name}: HTTP {reply.status}: {reply.body}")
    if not asyncio.run(_wait_served(controller, name, SERVED_WITHIN_S)):
        raise RemoteEvalError(
            f"the controller did not serve '{name}' within {SERVED_WITHIN_S:.0f} s of its upload"
        )
    return Plugged(name, reply.status, time.monotonic() - t0)


def run_plugged(
    checkpoint: Path,
    course: Course,
    names: tuple[str, ...],
    plugged: tuple[str, ...],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Recording, Course, list[Plugged]]:
    """Serve ``checkpoint`` with the databases of ``names`` not in ``plugged`` preloaded,
    register the ``plugged`` ones through POST /databases, then drive ``course``."""
    preloaded = [n for n in names if n not in plugged]
    if not preloaded:
        raise ValueError("at least one database must be preloaded (the course's first)")
    with tempfile.TemporaryDirectory(prefix="racon-plugin-store-") as store:
        plan = ReplicaPlan(
            store_dir=Path(store),
            databases=",".join(preloaded),
            slots=course.speed.shape[1],
            checkpoint=Path(checkpoint),
            retriever_port=free_port(),
            retriever_http_port=free_port(),
            controller_port=free_port(),
            metrics_port=free_port(),
        )
        replicas = ReplicaSet(plan)
        try:
            # Inside the try: a replica that never turns healthy leaves none running.
            replicas.start()
            controller = replicas.controllers[0].grpc
            done = [plug_in(replicas.retrievers[0].http, controller, n) for n in plugged]
            episodes = asyncio.run(drive_course(controller, course, names, progress))
        finally:
            replicas.stop()
    rec, served = recording(episodes, names, course.name)
    return rec, served, done
