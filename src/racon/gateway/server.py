"""Running the gateway: uvicorn on the caller's asyncio loop, or on a thread for tests.

``GatewayServer.start`` connects the controller client (live mode) or reads the recording
(replay mode), opens the recorder if asked, and listens; ``stop`` closes all of it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass

import uvicorn

from racon.api.controller_client import ControllerClient
from racon.gateway.app import GatewayContext, create_app
from racon.gateway.recording import FrameRecorder, read_recording
from racon.gateway.settings import GatewaySettings
from racon.runtime.grpc_server import ThreadedProcess, serve_until_signal

log = logging.getLogger(__name__)
MAX_WS_MESSAGE_BYTES = 64 * 1024  # a goal is ~200 bytes


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handlers: the process that runs it stops it."""

    @contextlib.contextmanager
    def capture_signals(self):
        yield


@dataclass
class GatewayServer:
    settings: GatewaySettings
    ctx: GatewayContext | None = None
    port: int = 0
    _http: _Uvicorn | None = None
    _task: asyncio.Task | None = None

    @property
    def url(self) -> str:
        host = self.settings.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.port}/"

    async def start(self) -> GatewayServer:
        s = self.settings
        ctx = GatewayContext(settings=s)
        if s.replay is not None:
            ctx.recording = await asyncio.to_thread(read_recording, s.replay, s.replay_session)
        else:
            ctx.client = await ControllerClient(s.controller_address).__aenter__()
            if s.record is not None:
                ctx.recorder = FrameRecorder(
                    s.record, source=f"racon view ({s.controller_address})"
                )
        self.ctx = ctx
        config = uvicorn.Config(
            create_app(ctx),
            host=s.host,
            port=s.port,
            log_level=s.log_level.lower(),
            access_log=False,
            lifespan="off",
            ws="websockets-sansio",
            ws_max_size=MAX_WS_MESSAGE_BYTES,
            ws_ping_interval=20.0,
        )
        self._http = _Uvicorn(config)
        self._task = asyncio.create_task(self._http.serve())
        while not self._http.started:
            if self._task.done():
                self._task.result()
                raise OSError(f"cannot serve HTTP on {s.host}:{s.port}")
            await asyncio.sleep(0.01)
        self.port = self._http.servers[0].sockets[0].getsockname()[1]
        log.info("gateway serving the viewer at %s", self.url)
        return self

    async def stop(self) -> None:
        if self._http is not None:
            self._http.should_exit = True
            if self._task is not None:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(self._task, 10)
        if self.ctx is not None:
            if self.ctx.client is not None:
                await self.ctx.client.close()
            if self.ctx.recorder is not None:
                self.ctx.recorder.close()

    async def serve_forever(self, started=None) -> None:
        await serve_until_signal(self, log, "stopping the gateway", started)


class ThreadedGateway(ThreadedProcess[GatewayServer]):
    """A gateway on a private event loop in a background thread (tests)."""

    def __init__(self, settings: GatewaySettings):
        super().__init__(GatewayServer(settings))
