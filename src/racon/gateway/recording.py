"""Frame recordings: a session's frames in a JSON-lines file, and their replay.

The file is plain text, one JSON object per line (no pickles, readable by anything):

- line 1, the header: ``{"type": "header", "format": "racon-frames", "version": 1,
  "created_unix_s": ..., "source": "...", "controller": {...status...}}``;
- then one line per event, exactly the viewer's WebSocket messages (``frames``): frames
  (``"type": "frame"``) and refused goals (``"type": "error"``), each with ``recv_s``, the
  seconds since the recording began when it was received.

``racon record`` (a scripted drive) and ``racon view --record`` (every viewer session)
write them; ``racon replay FILE`` plays one back in the web viewer at the recorded pace.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

FORMAT = "racon-frames"
VERSION = 1


class RecordingError(ValueError):
    """A file that is not a frame recording of a version this code reads."""


class FrameRecorder:
    """Append frames to a JSON-lines file (thread-safe; flushed every ``flush_every``)."""

    def __init__(
        self,
        path: str | Path,
        source: str,
        controller: dict | None = None,
        flush_every: int = 30,
        max_events: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._since_flush = 0
        self.flush_every = flush_every
        self.max_events = max_events
        self.events = 0
        header = {
            "type": "header",
            "format": FORMAT,
            "version": VERSION,
            "created_unix_s": round(time.time(), 3),
            "source": source,
            "controller": controller,
        }
        self._file.write(json.dumps(header) + "\n")
        self._file.flush()

    def write(self, event: dict) -> bool:
        """Record a frame or error message; False once closed or ``max_events`` is reached."""
        with self._lock:
            if self._file.closed or (
                self.max_events is not None and self.events >= self.max_events
            ):
                return False
            line = {**event, "recv_s": round(time.monotonic() - self._t0, 4)}
            self._file.write(json.dumps(line, separators=(",", ":")) + "\n")
            self.events += 1
            self._since_flush += 1
            if self._since_flush >= self.flush_every:
                self._file.flush()
                self._since_flush = 0
            return True

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> FrameRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class Recording:
    header: dict
    frames: list[dict]  # one session's frames, in order
    sessions: list[str]  # every session in the file, in order of appearance
    session_id: str

    @property
    def duration_s(self) -> float:
        if len(self.frames) < 2:
            return 0.0
        return float(self.frames[-1]["sim_time_s"] - self.frames[0]["sim_time_s"])

    def summary(self) -> dict:
        dbs = sorted({f["reference"]["database"] for f in self.frames})
        return {
            "frames": len(self.frames),
            "duration_s": round(self.duration_s, 3),
            "session_id": self.session_id,
            "sessions": self.sessions,
            "databases": dbs,
            "source": self.header.get("source", ""),
            "created_unix_s": self.header.get("created_unix_s"),
        }


def read_recording(path: str | Path, session_id: str | None = None) -> Recording:
    """The frames of one session (the first in the file unless ``session_id`` names one)."""
    path = Path(path)
    frames: dict[str, list[dict]] = {}
    header = None
    with path.open(encoding="utf-8") as f:
        for number, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                event = json.loads(line)
            except ValueError as exc:
                raise RecordingError(f"{path}:{number}: not JSON ({exc})") from None
            if not isinstance(event, dict):
                raise RecordingError(f"{path}:{number}: not a JSON object")
            if header is None:
                if event.get("type") != "header" or event.get("format") != FORMAT:
                    raise RecordingError(f"{path}: not a {FORMAT} file (no header on line 1)")
                if event.get("version") != VERSION:
                    raise RecordingError(
                        f"{path}: version {event.get('version')}, this code reads {VERSION}"
                    )
                header = event
                continue
            if event.get("type") != "frame":
                continue
            try:
                frames.setdefault(str(event["session_id"]), []).append(event)
                float(event["sim_time_s"])
            except (KeyError, TypeError, ValueError):
                raise RecordingError(
                    f"{path}:{number}: a frame without session_id/sim_time_s"
                ) from None
    if header is None:
        raise RecordingError(f"{path}: empty file")
    if not frames:
        raise RecordingError(f"{path}: no frames")
    sessions = list(frames)
    chosen = session_id or sessions[0]
    if chosen not in frames:
        raise RecordingError(f"{path}: no session {chosen} (sessions: {', '.join(sessions)})")
    return Recording(header, frames[chosen], sessions, chosen)


async def play(
    recording: Recording,
    send: Callable[[dict], Awaitable[None]],
    speed: float = 1.0,
    loop: bool = True,
    stop: asyncio.Event | None = None,
) -> int:
    """Send the frames at the pace of their ``sim_time_s`` (divided by ``speed``).

    Each frame goes out with ``replay: {"index", "of", "loop"}`` added; with ``loop`` it
    starts over after the last frame until ``stop`` is set. Returns the frames sent.
    """
    frames = recording.frames
    sent, lap = 0, 0
    while True:
        t_first = float(frames[0]["sim_time_s"])
        start = time.monotonic()
        for i, frame in enumerate(frames):
            due = start + (float(frame["sim_time_s"]) - t_first) / speed
            delay = due - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            if stop is not None and stop.is_set():
                return sent
            await send({**frame, "replay": {"index": i, "of": len(frames), "loop": lap}})
            sent += 1
        lap += 1
        if not loop:
            return sent
        await asyncio.sleep(0.5)  # a visible pause before it starts over
