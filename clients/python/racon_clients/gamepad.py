"""The interactive client: a gamepad (or the keyboard) steers one character.

Every ``1 / rate_hz`` s the device is read, the stick (already through the dead zone) is
smoothed (:class:`~racon_clients.sticks.Smoother`) and turned into a world stick; a goal
goes out when the stick moved by more than ``min_change`` or ``resend_s`` passed. Button
events: push (a sideways shove of ``push_mps``, physics mode only), next/previous
database, quit. Frames are read concurrently and handed to ``on_frame`` (the live view).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import grpc

from racon.api.controller_client import ControllerClient
from racon_clients.sticks import SMOOTHING_S, Smoother, screen_to_world
from racon_clients.stream import DriveStream, is_frame


@dataclass(frozen=True)
class PadConfig:
    rate_hz: float = 30.0
    smoothing_s: float = SMOOTHING_S
    min_change: float = 0.01
    resend_s: float = 1.0
    push_mps: float = 1.5


@dataclass
class PadState:
    """What the client knows, for the live view and the summary."""

    database: str
    databases: list[str]
    device: str
    frames: int = 0
    goals_sent: int = 0
    errors: list[str] = field(default_factory=list)
    stick: tuple[float, float] = (0.0, 0.0)
    sent: list[tuple[float, float]] = field(default_factory=list)  # world sticks sent, in order
    frame: object = None
    databases_seen: set[str] = field(default_factory=set)


async def play(
    address: str,
    device,
    database: str = "locomotion",
    duration_s: float | None = None,
    config: PadConfig = PadConfig(),
    on_frame: Callable[[PadState], None] | None = None,
) -> dict:
    """Drive one character from ``device`` until quit or ``duration_s``; returns a summary."""
    async with ControllerClient(address) as client:
        status = await client.status()
        dbs = list(status.databases)
        if database not in dbs:
            raise ValueError(f"the controller does not serve {database!r} (it serves {dbs})")
        state = PadState(database, dbs, getattr(device, "name", type(device).__name__))
        stream = DriveStream(client, database=database, stick=(0.0, 0.0))
        reader = asyncio.create_task(_read(stream, state, on_frame))
        smoother = Smoother(config.smoothing_s)
        period = 1.0 / config.rate_hz
        start = last = time.monotonic()
        last_sent, last_sent_at = (0.0, 0.0), start
        try:
            while duration_s is None or time.monotonic() - start < duration_s:
                await asyncio.sleep(max(0.0, last + period - time.monotonic()))
                now = time.monotonic()
                dt, last = now - last, now
                if reader.done():
                    reader.result()  # the stream ended: raise why
                    break
                reading = device.read()
                world = screen_to_world(reading.right, reading.up)
                state.stick = smoother.update(world, dt)
                moved = max(abs(a - b) for a, b in zip(state.stick, last_sent, strict=True))
                if moved > config.min_change or now - last_sent_at >= config.resend_s:
                    stream.send(stick=state.stick)
                    state.goals_sent += 1
                    state.sent.append(state.stick)
                    last_sent, last_sent_at = state.stick, now
                if "quit" in reading.events:
                    break
                for event in reading.events:
                    _button(event, stream, state, config)
        finally:
            stream.close()
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, grpc.aio.AioRpcError):
                await reader
    f = state.frame
    return {
        "device": state.device,
        "frames": state.frames,
        "goals_sent": state.goals_sent,
        "errors": state.errors,
        "database": state.database,
        "databases_seen": sorted(state.databases_seen),
        "final_speed_mps": None if f is None else f.speed_mps,
        "final_goal_speed_mps": None if f is None else f.goal.speed_mps,
        "mode": None if f is None else _mode(f),
    }


def _mode(frame) -> str:
    from racon.api.controller_convert import MODE_NAMES

    return MODE_NAMES.get(frame.mode, "unspecified")


def _button(event: str, stream: DriveStream, state: PadState, config: PadConfig) -> None:
    if event == "push":
        heading = state.frame.heading_rad if state.frame is not None else 0.0
        side = heading + math.pi / 2
        stream.send(
            impulse_mps=(config.push_mps * math.cos(side), config.push_mps * math.sin(side), 0.0)
        )
        state.goals_sent += 1
    elif event in ("next", "prev"):
        step = 1 if event == "next" else -1
        i = state.databases.index(state.database) if state.database in state.databases else 0
        state.database = state.databases[(i + step) % len(state.databases)]
        stream.send(database=state.database)
        state.goals_sent += 1


async def _read(stream: DriveStream, state: PadState, on_frame) -> None:
    async for resp in stream:
        if is_frame(resp):
            state.frames += 1
            state.frame = resp.frame
            state.databases_seen.add(resp.frame.reference.database)
            if on_frame is not None:
                on_frame(state)
        else:
            state.errors.append(resp.error.message)
