"""One browser session: a WebSocket on one side, a controller Drive stream on the other.

Two tasks per session. ``_from_browser`` parses the browser's messages: goals go up the
gRPC stream (a bounded queue), pings are answered at once. ``_from_controller`` drains the
gRPC stream as fast as frames come and leaves each in a one-frame :class:`Outbox`, which a
third task sends. A browser that reads slowly therefore gets the latest frame and skips
stale ones (counted), as the controller does for slow gRPC clients; nothing queues up in
the gRPC window. Refused goals (error events) are never dropped.

How a session ends: the browser leaves (the gRPC call is cancelled, the controller frees
the slot), or the stream ends (``{"type": "end", "code": ...}`` then a close code:
1000 for OK, 1008 for INVALID_ARGUMENT, 1013 for RESOURCE_EXHAUSTED or UNAVAILABLE).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque

import grpc
from starlette.websockets import WebSocket, WebSocketState

from racon.api.controller_client import ControllerClient
from racon.gateway.frames import (
    MessageError,
    goal_from_json,
    parse_message,
    response_to_json,
    status_to_json,
)
from racon.gateway.recording import FrameRecorder

log = logging.getLogger(__name__)

MAX_PENDING_GOALS = 64
CLOSE_CODES = {
    grpc.StatusCode.OK: 1000,
    grpc.StatusCode.INVALID_ARGUMENT: 1008,
    grpc.StatusCode.RESOURCE_EXHAUSTED: 1013,
    grpc.StatusCode.UNAVAILABLE: 1013,
}


def dumps(obj: dict) -> str:
    return json.dumps(obj, separators=(",", ":"))


class Outbox:
    """The latest frame plus every error event not yet sent (asyncio, one loop)."""

    def __init__(self) -> None:
        self._frame: dict | None = None
        self._others: deque[dict] = deque()
        self._ready = asyncio.Event()
        self.dropped = 0
        self.closed = False

    def put_frame(self, frame: dict) -> None:
        if self._frame is not None:
            self.dropped += 1
        self._frame = frame
        self._ready.set()

    def put(self, message: dict) -> None:
        self._others.append(message)
        self._ready.set()

    def close(self) -> None:
        self.closed = True
        self._ready.set()

    async def take(self) -> list[dict]:
        """Wait for something to send; [] once closed and empty."""
        while not (self._others or self._frame is not None or self.closed):
            self._ready.clear()
            await self._ready.wait()
        out = list(self._others)
        self._others.clear()
        if self._frame is not None:
            out.append({**self._frame, "gateway_dropped": self.dropped})
            self._frame = None
        return out


async def _send_all(ws: WebSocket, box: Outbox) -> None:
    while True:
        batch = await box.take()
        if not batch:
            return
        for message in batch:
            await ws.send_text(dumps(message))


async def _from_browser(ws: WebSocket, goals: asyncio.Queue, box: Outbox) -> None:
    while True:
        event = await ws.receive()
        if event["type"] == "websocket.disconnect":
            return
        text = event.get("text")
        if text is None:
            text = (event.get("bytes") or b"").decode("utf-8", errors="replace")
        try:
            msg = parse_message(text)
            kind = msg["type"]
            if kind == "ping":
                box.put({"type": "pong", "t": msg.get("t"), "gateway_unix_s": time.time()})
            elif kind == "goal":
                goals.put_nowait(goal_from_json(msg))
            else:
                raise MessageError(f"unknown message type {kind!r}")
        except MessageError as exc:
            box.put({"type": "error", "kind": "invalid_message", "message": str(exc)})
        except asyncio.QueueFull:
            box.put(
                {"type": "error", "kind": "invalid_message", "message": "too many goals at once"}
            )


async def _from_controller(call, box: Outbox, recorder: FrameRecorder | None) -> None:
    async for resp in call:
        message = response_to_json(resp)
        if recorder is not None:
            recorder.write(message)
        if message["type"] == "frame":
            box.put_frame(message)
        else:
            box.put(message)


async def drive_session(
    ws: WebSocket,
    client: ControllerClient,
    recorder: FrameRecorder | None = None,
    hello: dict | None = None,
) -> str:
    """Serve one accepted WebSocket until either side ends; returns how it ended."""
    try:
        status = status_to_json(await client.status())
    except grpc.aio.AioRpcError as exc:
        await _end(ws, exc.code(), f"controller unreachable: {exc.details()}")
        return exc.code().name
    await ws.send_text(
        dumps({"type": "hello", "mode": "live", "controller": status, **(hello or {})})
    )

    goals: asyncio.Queue = asyncio.Queue(maxsize=MAX_PENDING_GOALS)

    async def requests():
        while True:
            item = await goals.get()
            if item is None:
                return
            yield item

    call = client.drive(requests())
    box = Outbox()
    reader = asyncio.create_task(_from_browser(ws, goals, box), name="ws-in")
    upstream = asyncio.create_task(_from_controller(call, box, recorder), name="grpc-in")
    sender = asyncio.create_task(_send_all(ws, box), name="ws-out")
    tasks = (reader, upstream, sender)
    ended = "browser"
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        if upstream in done:
            exc = upstream.exception()
            if exc is None:
                code, details = grpc.StatusCode.OK, "the controller ended the stream"
            elif isinstance(exc, grpc.aio.AioRpcError):
                code, details = exc.code(), exc.details() or ""
            else:
                code, details = grpc.StatusCode.INTERNAL, f"{type(exc).__name__}: {exc}"
            ended = code.name
            box.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(sender, 2.0)  # flush what is waiting
            await _end(ws, code, details)
        elif sender in done and sender.exception() is not None:
            log.debug("sending to the browser failed: %s", sender.exception())
    finally:
        call.cancel()
        with contextlib.suppress(asyncio.QueueFull):
            goals.put_nowait(None)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
    return ended


async def _end(ws: WebSocket, code: grpc.StatusCode, details: str) -> None:
    if ws.application_state != WebSocketState.CONNECTED:
        return
    with contextlib.suppress(Exception):
        await ws.send_text(dumps({"type": "end", "code": code.name, "details": details}))
        await ws.close(code=CLOSE_CODES.get(code, 1011), reason=code.name)
