"""The gateway's HTTP and WebSocket application (FastAPI).

Routes:

- ``GET /`` and the bundle's files: the built viewer (``clients/web/dist``, ``make web``);
- ``GET /api/config``: live or replay, the addresses the gateway talks to;
- ``GET /api/model``: the humanoid's geometry exported from the MJCF (``gateway.model``);
- ``GET /api/status``: the controller's status (mode, policy, databases, joint names);
- ``GET /api/databases``: the databases to pick from: the controller's, and those the
  retriever serves (``GET /databases`` of its REST API) including ones registered at run
  time, each marked with who serves it;
- ``WS /ws/drive``: one character (``gateway.bridge``); ``WS /ws/replay``: a recording;
- ``GET /healthz``.

Errors are RFC 9457 ``application/problem+json``. WebSockets from another origin than the
page's own (or ``allowed_origins``) are refused, so a foreign page cannot drive characters
through a gateway on localhost.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import grpc
from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from racon.api.controller_client import ControllerClient
from racon.gateway.bridge import drive_session, dumps
from racon.gateway.frames import status_to_json
from racon.gateway.model import model_json
from racon.gateway.recording import FrameRecorder, Recording, play
from racon.gateway.settings import GatewaySettings

log = logging.getLogger(__name__)
PROBLEM = "application/problem+json"
STATUS_CACHE_S = 2.0
NOT_BUILT = """<!doctype html><meta charset="utf-8"><title>RACon viewer not built</title>
<body style="font-family:sans-serif;max-width:40em;margin:3em auto">
<h1>The viewer is not built</h1><p>Build it once with <code>make web</code>
(<code>npm ci</code> and <code>npm run build</code> in <code>clients/web</code>), then reload.
The gateway looked in <code>{web_dir}</code>.</p></body>"""


@dataclass
class GatewayContext:
    settings: GatewaySettings
    client: ControllerClient | None = None  # None in replay mode
    recorder: FrameRecorder | None = None
    recording: Recording | None = None
    sessions: int = 0
    sessions_total: int = 0
    _status: tuple[float, dict] | None = field(default=None, repr=False)

    async def controller_status(self) -> dict:
        now = time.monotonic()
        if self._status is not None and now - self._status[0] < STATUS_CACHE_S:
            return self._status[1]
        status = status_to_json(await self.client.status())
        self._status = (now, status)
        return status


def problem(status: int, title: str, detail: str) -> JSONResponse:
    return JSONResponse(
        {"type": "about:blank", "title": title, "status": status, "detail": detail},
        status_code=status,
        media_type=PROBLEM,
    )


def _retriever_databases(url: str) -> list[dict]:
    from racon.api.rest_client import RestClient

    reply = RestClient(url, timeout_s=1.5).list()
    if reply.status != 200:
        raise OSError(f"GET {url}/databases answered {reply.status}")
    return reply.body.get("databases", [])


def _origin_allowed(ws: WebSocket, allowed: list[str]) -> bool:
    origin = ws.headers.get("origin")
    if origin is None:  # not a browser: scripts and tests may connect
        return True
    origin = origin.rstrip("/")
    if origin in allowed:
        return True
    return urlsplit(origin).netloc == ws.headers.get("host", "")


def create_app(ctx: GatewayContext) -> FastAPI:
    s = ctx.settings
    app = FastAPI(
        title="RACon gateway",
        version="1",
        description="The web viewer and its WebSocket bridge to the controller's Drive stream.",
    )
    web_dir = Path(s.web_dir)

    @app.get("/healthz", include_in_schema=False)
    async def healthz() -> dict:
        return {"status": "ok", "sessions": ctx.sessions}

    @app.get("/api/config")
    async def config() -> dict:
        """How the page should run: live (steer a character) or replay (watch a file)."""
        return {
            "mode": "replay" if ctx.recording is not None else "live",
            "controller_address": None if ctx.client is None else s.controller_address,
            "retriever_url": s.retriever_url,
            "recording": None if ctx.recording is None else ctx.recording.summary(),
            "recording_to": None if ctx.recorder is None else str(ctx.recorder.path),
        }

    @app.get("/api/model")
    async def model() -> dict:
        """Bodies, joints and geoms of the humanoid, from the compiled MJCF."""
        return model_json()

    @app.get("/api/status", responses={503: {"description": "controller unreachable"}})
    async def status():
        """The controller's GetControllerStatus as JSON."""
        if ctx.client is None:
            return problem(404, "No controller", "the gateway replays a recording")
        try:
            return await ctx.controller_status()
        except grpc.aio.AioRpcError as exc:
            return problem(503, "Controller unreachable", f"{exc.code().name}: {exc.details()}")

    @app.get("/api/databases")
    async def databases():
        """Databases to pick: the controller's, then the retriever's (run-time ones too)."""
        rows: dict[str, dict] = {}
        controller_error = retriever_error = None
        if ctx.client is not None:
            try:
                for name in (await ctx.controller_status())["databases"]:
                    rows[name] = {"name": name, "controller": True, "retriever": None}
            except grpc.aio.AioRpcError as exc:
                controller_error = f"{exc.code().name}: {exc.details()}"
        elif ctx.recording is not None:
            for name in ctx.recording.summary()["databases"]:
                rows[name] = {"name": name, "controller": False, "retriever": None}
        served = None
        if s.retriever_url and ctx.client is not None:
            try:
                served = await asyncio.to_thread(_retriever_databases, s.retriever_url)
            except (OSError, ValueError) as exc:
                retriever_error = str(exc)
        for row in rows.values():
            row["retriever"] = None if served is None else False
        for info in served or []:
            row = rows.setdefault(
                info["name"], {"name": info["name"], "controller": False, "retriever": True}
            )
            row.update(retriever=True, clips=info.get("clips"), version=info.get("version"))
        return {
            "databases": list(rows.values()),
            "controller_error": controller_error,
            "retriever_url": s.retriever_url,
            "retriever_error": retriever_error,
        }

    @app.websocket("/ws/drive")
    async def ws_drive(ws: WebSocket) -> None:
        if not _origin_allowed(ws, s.allowed_origins):
            await ws.close(code=1008, reason="origin not allowed")
            return
        await ws.accept()
        if ctx.client is None:
            await _refuse(ws, "FAILED_PRECONDITION", "this gateway replays a recording", 1008)
            return
        if ctx.sessions >= s.max_sessions:
            await _refuse(ws, "RESOURCE_EXHAUSTED", f"the gateway holds {s.max_sessions}", 1013)
            return
        ctx.sessions += 1
        ctx.sessions_total += 1
        try:
            how = await drive_session(ws, ctx.client, ctx.recorder)
            log.info("drive session ended: %s", how)
        finally:
            ctx.sessions -= 1

    @app.websocket("/ws/replay")
    async def ws_replay(ws: WebSocket) -> None:
        if not _origin_allowed(ws, s.allowed_origins):
            await ws.close(code=1008, reason="origin not allowed")
            return
        await ws.accept()
        if ctx.recording is None:
            await _refuse(ws, "FAILED_PRECONDITION", "no recording is served (racon replay)", 1008)
            return
        rec = ctx.recording
        header = rec.header
        await ws.send_text(
            dumps(
                {
                    "type": "hello",
                    "mode": "replay",
                    "controller": header.get("controller"),
                    "recording": rec.summary(),
                }
            )
        )

        async def send(frame: dict) -> None:
            await ws.send_text(dumps(frame))

        async def drain() -> None:  # answer pings, notice the browser leaving
            while True:
                event = await ws.receive()
                if event["type"] == "websocket.disconnect":
                    return

        listener = asyncio.create_task(drain())
        player = asyncio.create_task(play(rec, send, speed=s.replay_speed, loop=True))
        try:
            await asyncio.wait({listener, player}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in (listener, player):
                t.cancel()
                with contextlib.suppress(BaseException):
                    await t

    @app.get("/", include_in_schema=False)
    async def index():
        page = web_dir / "index.html"
        if not page.is_file():
            return HTMLResponse(NOT_BUILT.format(web_dir=web_dir), status_code=503)
        return FileResponse(page, headers={"Cache-Control": "no-cache"})

    app.mount("/", StaticFiles(directory=web_dir, check_dir=False), name="viewer")

    @app.exception_handler(404)
    async def _not_found(request: Request, exc):
        return problem(404, "Not Found", f"no such path {request.url.path}")

    return app


async def _refuse(ws: WebSocket, code: str, details: str, close_code: int) -> None:
    with contextlib.suppress(Exception):
        await ws.send_text(dumps({"type": "end", "code": code, "details": details}))
        await ws.close(code=close_code, reason=code)
