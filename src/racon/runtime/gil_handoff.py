"""Background work that gives the interpreter lock back sooner.

A thread that wants the GIL while another runs Python code waits for the holder to drop
it, which CPython asks of the holder only after the switch interval (5 ms by default). The
controller's step takes the GIL back after every call into MuJoCo, torch or hnswlib, many
times per step; while a background thread (the database follower taking in a new
database) runs Python, each take-back can cost up to one interval, and the step ends tens
of milliseconds late (``benchmarks/database_intake.py``). A shorter interval while such
work runs bounds each wait by it instead; the background work itself is switched away
from more often, which it can afford.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

BACKGROUND_SWITCH_INTERVAL_S = 0.0005

_lock = threading.Lock()
_active = 0
_default = sys.getswitchinterval()


@contextmanager
def short_switch_interval(interval_s: float = BACKGROUND_SWITCH_INTERVAL_S) -> Iterator[None]:
    """Run the body with the interpreter's switch interval at most ``interval_s``. Of
    overlapping bodies (other threads) the shortest interval holds until the last ends;
    then the interval in force before the first comes back."""
    global _active, _default
    with _lock:
        if _active == 0:
            _default = sys.getswitchinterval()
        _active += 1
        sys.setswitchinterval(min(interval_s, sys.getswitchinterval()))
    try:
        yield
    finally:
        with _lock:
            _active -= 1
            if _active == 0:
                sys.setswitchinterval(_default)
