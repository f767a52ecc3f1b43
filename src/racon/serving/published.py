"""The policy versions a trainer publishes to Redis, read by a serving controller.

The keys are those of ``racon.distributed.publish``: ``{prefix}{run}:latest`` (a hash
naming the newest version, its key and its bytes' sha256) and the pub/sub channel
``{prefix}{run}:events``, where each version is announced once readable. The controller's
hub (``racon.serving.hub``) asks for the newest version at start and whenever an
announcement arrives, or every ``poll_s`` in case one was missed, and loads each new one.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from dataclasses import dataclass

from racon.distributed.publish import DEFAULT_PREFIX


class PolicyRegistryError(RuntimeError):
    """Redis cannot be reached, or the version named in ``latest`` cannot be read."""


@dataclass(frozen=True)
class PublishedVersion:
    version: int
    key: str  # of the bytes
    sha256: str


class PolicyFeed:
    def __init__(
        self, url: str, run: str, prefix: str = DEFAULT_PREFIX, timeout_s: float = 5.0
    ) -> None:
        import redis

        self.run = run
        self.prefix = prefix
        self._errors = (redis.RedisError, OSError)
        self._redis = redis.Redis.from_url(
            url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s
        )
        self._pubsub = None
        self._closed = False
        try:
            self._subscribe()  # before the first ``latest``: no announcement falls between
        except self._errors as exc:
            raise PolicyRegistryError(f"cannot reach Redis for policy run '{run}': {exc}") from exc

    @property
    def latest_key(self) -> str:
        return f"{self.prefix}{self.run}:latest"

    @property
    def channel(self) -> str:
        return f"{self.prefix}{self.run}:events"

    def latest(self) -> PublishedVersion | None:
        """The newest published version, or None while nothing is published."""
        try:
            info = self._redis.hgetall(self.latest_key)
        except self._errors as exc:
            raise PolicyRegistryError(f"reading {self.latest_key}: {exc}") from exc
        if not info:
            return None
        return PublishedVersion(
            int(info[b"version"]), info[b"key"].decode(), info[b"sha256"].decode()
        )

    def fetch(self, published: PublishedVersion) -> bytes:
        """The version's bytes, exactly those ``latest`` announced (checked by their hash)."""
        try:
            blob = self._redis.get(published.key)
        except self._errors as exc:
            raise PolicyRegistryError(f"reading {published.key}: {exc}") from exc
        if blob is None or hashlib.sha256(blob).hexdigest() != published.sha256:
            # Dropped or overwritten since ``latest`` was read (a newer version moved it on).
            raise PolicyRegistryError(f"{published.key} changed while being read")
        return blob

    def _subscribe(self) -> None:
        self._pubsub = self._redis.pubsub(ignore_subscribe_messages=True)
        self._pubsub.subscribe(self.channel)

    def wait(self, timeout: float) -> bool:
        """Block until a version is announced (True) or ``timeout`` s passed (False)."""
        if self._closed:
            return False
        try:
            if self._pubsub is None:
                self._subscribe()
            message = self._pubsub.get_message(timeout=timeout)
            while message is not None and self._pubsub.get_message(timeout=0) is not None:
                pass  # only the newest version matters
            return message is not None
        except Exception:  # connection lost: the poll catches up once it is back
            self._pubsub = None
            time.sleep(min(timeout, 0.5))
            return False

    def close(self) -> None:
        self._closed = True
        if self._pubsub is not None:
            with contextlib.suppress(Exception):
                self._pubsub.close()
        self._redis.close()
