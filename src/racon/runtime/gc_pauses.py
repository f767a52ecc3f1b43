"""How long Python's garbage collector stops this process, one pause per collection.

A collection holds the GIL for its whole length, so in a server on a 30 Hz clock every
pause of the oldest generation (which walks every long-lived object: torch, MuJoCo,
gRPC, the databases) delays the frames of every stream at once.
"""

from __future__ import annotations

import gc
import time
from collections import deque


class GcPauseRecorder:
    """Times each collection of the process through ``gc.callbacks``.

    The callback can run inside any allocation, one made under a metric's (non-reentrant)
    lock included, so it takes no lock itself: it appends to a bounded deque, and the
    owner moves the pauses to its metrics with ``drain`` from ordinary code.
    """

    def __init__(self, keep: int = 4096) -> None:
        self._pending: deque[tuple[int, float]] = deque(maxlen=keep)
        self._started = 0.0

    def _on_gc(self, phase: str, info: dict) -> None:
        now = time.perf_counter()
        if phase == "start":
            self._started = now
        else:
            self._pending.append((info["generation"], now - self._started))

    def install(self) -> GcPauseRecorder:
        gc.callbacks.append(self._on_gc)
        return self

    def remove(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def drain(self) -> list[tuple[int, float]]:
        """The (generation, seconds) of the collections since the last drain, oldest first."""
        out = []
        while self._pending:
            out.append(self._pending.popleft())
        return out


def freeze_survivors() -> int:
    """Collect once, then move every object still alive to the permanent generation, which
    no later collection walks; returns how many were frozen. Meant for the end of a
    server's start-up, where nearly everything alive stays alive."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
