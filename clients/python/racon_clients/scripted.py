"""Scripted goal courses: a list of timed segments, driven against the controller, with
every frame optionally recorded to a file for ``racon replay``.

A segment is ``{"at_s": 3, "direction_deg": 90, "speed_mps": 1.5, "database": "zombie"}``
(direction and speed), or with ``"stick": [x, y]`` instead, and optionally ``"push":
[dvx, dvy, dvz]``. Keys other than these are refused, so a typo does not pass silently.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass

import grpc

from racon.api.controller_client import ControllerClient
from racon.gateway.frames import response_to_json, status_to_json
from racon.gateway.recording import FrameRecorder
from racon_clients.stream import DriveStream, is_frame

SEGMENT_KEYS = {"at_s", "direction_deg", "speed_mps", "database", "stick", "push"}


@dataclass(frozen=True)
class Segment:
    at_s: float
    direction_deg: float | None = None
    speed_mps: float | None = None
    database: str = ""
    stick: tuple[float, float] | None = None
    push: tuple[float, float, float] | None = None

    def goal(self) -> dict:
        kw: dict = {"database": self.database}
        if self.stick is not None:
            kw["stick"] = self.stick
        elif self.direction_deg is not None or self.speed_mps is not None:
            kw["direction_rad"] = math.radians(self.direction_deg or 0.0)
            kw["speed_mps"] = self.speed_mps or 0.0
        if self.push is not None:
            kw["impulse_mps"] = self.push
        return kw


def parse_course(items: list[dict]) -> list[Segment]:
    """Segments from plain values (YAML or JSON), checked and sorted by ``at_s``."""
    if not items:
        raise ValueError("a course needs at least one segment")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ValueError(f"segment {i}: not a mapping")
        unknown = set(item) - SEGMENT_KEYS
        if unknown:
            raise ValueError(
                f"segment {i}: unknown keys {sorted(unknown)} (known: {sorted(SEGMENT_KEYS)})"
            )
        if "at_s" not in item:
            raise ValueError(f"segment {i}: at_s is required")
        if "stick" in item and ("direction_deg" in item or "speed_mps" in item):
            raise ValueError(f"segment {i}: give stick or direction_deg/speed_mps, not both")
        out.append(
            Segment(
                at_s=float(item["at_s"]),
                direction_deg=None if "direction_deg" not in item else float(item["direction_deg"]),
                speed_mps=None if "speed_mps" not in item else float(item["speed_mps"]),
                database=str(item.get("database", "")),
                stick=None if "stick" not in item else tuple(float(v) for v in item["stick"]),
                push=None if "push" not in item else tuple(float(v) for v in item["push"]),
            )
        )
    return sorted(out, key=lambda s: s.at_s)


def _angle_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.atan2(math.sin(a - b), math.cos(a - b))))


async def run_course(
    address: str,
    course: list[Segment],
    duration_s: float | None = None,
    database: str = "locomotion",
    record: str | None = None,
) -> dict:
    """Drive ``course``; returns a summary, per segment: frames, mean speed and the mean
    angle between the velocity and the goal direction over the segment's second half."""
    if duration_s is None:
        duration_s = course[-1].at_s + 4.0
    first = course[0].goal() if course[0].at_s <= 0 else {}
    first["database"] = first.get("database") or database
    rest = course[1:] if course[0].at_s <= 0 else course
    async with ControllerClient(address) as client:
        status = await client.status()
        recorder = (
            FrameRecorder(
                record, source=f"racon record ({address})", controller=status_to_json(status)
            )
            if record
            else None
        )
        stream = DriveStream(client, **first)
        frames: list = []
        errors: list[str] = []
        start = time.monotonic()

        async def read() -> None:
            async for resp in stream:
                if recorder is not None:
                    recorder.write(response_to_json(resp))
                if is_frame(resp):
                    frames.append((time.monotonic() - start, resp.frame))
                else:
                    errors.append(resp.error.message)

        reader = asyncio.create_task(read())
        try:
            for seg in rest:
                await asyncio.sleep(max(0.0, start + seg.at_s - time.monotonic()))
                if reader.done():
                    break
                stream.send(**seg.goal())
            await asyncio.sleep(max(0.0, start + duration_s - time.monotonic()))
            if reader.done():
                reader.result()
        finally:
            stream.close()
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, grpc.aio.AioRpcError):
                await reader
            if recorder is not None:
                recorder.close()
    return _summary(course, frames, errors, duration_s, record)


def _summary(course, frames, errors, duration_s, record) -> dict:
    segments = []
    bounds = [s.at_s for s in course] + [duration_s]
    for i, seg in enumerate(course):
        lo, hi = bounds[i], bounds[i + 1]
        mid = (lo + hi) / 2
        late = [f for t, f in frames if mid <= t < hi]
        speed = sum(f.speed_mps for f in late) / len(late) if late else None
        moving = [f for f in late if f.speed_mps > 0.3 and f.goal.speed_mps > 0.3]
        err = (
            sum(
                _angle_deg(
                    math.atan2(f.root_velocity_mps[1], f.root_velocity_mps[0]), f.goal.direction_rad
                )
                for f in moving
            )
            / len(moving)
            if moving
            else None
        )
        segments.append(
            {
                "at_s": seg.at_s,
                "goal": {k: v for k, v in seg.goal().items() if v not in ("", None)},
                "frames": sum(1 for t, _ in frames if lo <= t < hi),
                "mean_speed_mps_second_half": None if speed is None else round(speed, 3),
                "mean_heading_error_deg_second_half": None if err is None else round(err, 1),
                "databases": sorted({f.reference.database for f in late}),
            }
        )
    last = frames[-1][1] if frames else None
    return {
        "frames": len(frames),
        "errors": errors,
        "duration_s": duration_s,
        "segments": segments,
        "final_position_m": None if last is None else [round(v, 3) for v in last.root_position_m],
        "databases_seen": sorted({f.reference.database for _, f in frames}),
        "recorded_to": record,
    }
