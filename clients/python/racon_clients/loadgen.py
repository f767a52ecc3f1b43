"""A load generator: N concurrent Drive streams for a bounded time.

Each stream opens with a random goal on one of the databases (round robin), changes its
goal every ``change_every_s`` and counts what comes back. After ``warmup_s`` it records
the interval between consecutive frames and each frame's lateness (arrival minus the
frame's ``scheduled_unix_s``; meaningful when client and server share a clock). A bare
asyncio loop sleeping one control period runs beside the streams in the same process, so
a stall of the machine shows up in its intervals too and can be told apart from the
server's.

The report: frames received, frames per stream per second against the control rate,
interval and lateness p50/p99/max in ms, errors by kind (refused goals, and RPC errors
by status code), streams that failed, and the frames the server skipped (slow reading).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import time
from collections import Counter

import grpc
import numpy as np

from racon.api.controller_client import ControllerClient
from racon_clients.stream import DriveStream, is_frame


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values) * 1000.0
    return {
        "p50": round(float(np.percentile(a, 50)), 2),
        "p99": round(float(np.percentile(a, 99)), 2),
        "max": round(float(a.max()), 2),
        "n": int(a.size),
    }


class _StreamStats:
    def __init__(self) -> None:
        self.frames = 0
        self.intervals: list[float] = []
        self.lateness: list[float] = []
        self.errors: Counter = Counter()
        self.dropped = 0
        self.failed: str | None = None
        self.last_arrival: float | None = None


async def _one(client, index, databases, max_speed, change_every_s, warm_at, stop_at, rng, stats):
    db = databases[index % len(databases)]

    def goal() -> dict:
        return {
            "direction_rad": rng.uniform(-math.pi, math.pi),
            "speed_mps": rng.uniform(0.0, max_speed),
        }

    stream = DriveStream(client, database=db, **goal())
    next_change = time.monotonic() + change_every_s

    async def consume() -> None:
        nonlocal next_change
        async for resp in stream:
            now = time.monotonic()
            if is_frame(resp):
                stats.frames += 1
                f = resp.frame
                stats.dropped = f.frames_dropped
                if now >= warm_at:
                    if stats.last_arrival is not None:
                        stats.intervals.append(now - stats.last_arrival)
                    stats.lateness.append(max(0.0, time.time() - f.scheduled_unix_s))
                stats.last_arrival = now
            else:
                stats.errors[f"goal:{resp.error.kind}"] += 1
            if now >= next_change:
                stream.send(**goal())
                next_change = now + change_every_s

    task = asyncio.create_task(consume())
    try:
        await asyncio.wait_for(asyncio.shield(task), max(0.0, stop_at - time.monotonic()))
        stats.failed = "the stream ended early"
    except TimeoutError:
        pass  # the normal end: time is up
    except grpc.aio.AioRpcError as exc:
        stats.errors[f"rpc:{exc.code().name}"] += 1
        stats.failed = f"{exc.code().name}: {exc.details()}"
    finally:
        stream.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, grpc.aio.AioRpcError):
            await task


async def _bare_loop(period: float, warm_at: float, stop_at: float) -> list[float]:
    out, last = [], None
    due = time.monotonic()
    while time.monotonic() < stop_at:
        due += period
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        now = time.monotonic()
        if last is not None and now >= warm_at:
            out.append(now - last)
        last = now
    return out


async def run_load(
    address: str,
    streams: int = 10,
    seconds: float = 10.0,
    databases: list[str] | None = None,
    change_every_s: float = 2.0,
    warmup_s: float = 1.0,
    seed: int = 0,
) -> dict:
    """Run the load and return the report (see the module docstring)."""
    if streams < 1 or seconds <= 0:
        raise ValueError("streams must be >= 1 and seconds > 0")
    rng = random.Random(seed)
    async with ControllerClient(address) as client:
        status = await client.status()
        served = list(status.databases)
        dbs = databases or served
        unknown = [d for d in dbs if d not in served]
        if unknown:
            raise ValueError(f"the controller does not serve {unknown} (it serves {served})")
        hz = status.control_hz or 30.0
        max_speed = min(2.0, status.max_speed_mps or 2.0)
        t0 = time.monotonic()
        warm_at, stop_at = t0 + warmup_s, t0 + warmup_s + seconds
        stats = [_StreamStats() for _ in range(streams)]
        bare = asyncio.create_task(_bare_loop(1.0 / hz, warm_at, stop_at))
        await asyncio.gather(
            *(
                _one(client, i, dbs, max_speed, change_every_s, warm_at, stop_at, rng, s)
                for i, s in enumerate(stats)
            )
        )
        bare_intervals = await bare
    intervals = [v for s in stats for v in s.intervals]
    errors = sum((s.errors for s in stats), Counter())
    measured = sum(len(s.lateness) for s in stats)
    return {
        "address": address,
        "streams": streams,
        "seconds": seconds,
        "warmup_s": warmup_s,
        "control_hz": hz,
        "databases": dbs,
        "frames_received": sum(s.frames for s in stats),
        "frames_measured": measured,
        "frames_per_stream_per_s": round(measured / streams / seconds, 2),
        "interval_ms": _percentiles(intervals),
        "lateness_ms": _percentiles([v for s in stats for v in s.lateness]),
        "bare_loop_interval_ms": _percentiles(bare_intervals),
        "errors": {"total": sum(errors.values()), **dict(errors)},
        "streams_failed": [s.failed for s in stats if s.failed],
        "frames_dropped_by_server": sum(s.dropped for s in stats),
    }
