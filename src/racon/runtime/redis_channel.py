"""Waiting on a Redis pub/sub channel whose messages only say "something changed".

The database store and the policy feed both announce changes this way; their readers reread
the state itself and also poll, so a missed or lost message only delays them. A lost
connection is therefore not an error here: ``wait`` says nothing came and subscribes again
on the next call.
"""

from __future__ import annotations

import contextlib
import time


class ChannelWaiter:
    def __init__(self, client, channel: str) -> None:
        self._redis = client
        self.channel = channel
        self._pubsub = None
        self._closed = False

    def subscribe(self) -> None:
        self._pubsub = self._redis.pubsub(ignore_subscribe_messages=True)
        self._pubsub.subscribe(self.channel)

    def wait(self, timeout: float) -> bool:
        """Block until a message arrives (True) or ``timeout`` s passed (False)."""
        if self._closed:
            return False
        try:
            if self._pubsub is None:
                self.subscribe()
            message = self._pubsub.get_message(timeout=timeout)
            # Drain what else arrived: one wake-up covers them all.
            while message is not None and self._pubsub.get_message(timeout=0) is not None:
                pass
            return message is not None
        except Exception:  # connection lost: the reader's poll catches up once it is back
            self._pubsub = None
            time.sleep(min(timeout, 0.5))
            return False

    def close(self) -> None:
        """Stop waiting (``wait`` returns False from now on); the client stays open."""
        self._closed = True
        if self._pubsub is not None:
            with contextlib.suppress(Exception):
                self._pubsub.close()
