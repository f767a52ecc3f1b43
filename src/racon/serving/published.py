"""The policy versions a trainer publishes to Redis, read by a serving controller.

The keys are those of ``racon.distributed.publish``: ``{prefix}{run}:latest`` (a hash
naming the newest version, its key and its bytes' sha256) and the pub/sub channel
``{prefix}{run}:events``, where each version is announced once readable. The controller's
hub (``racon.serving.hub``) asks for the newest version at start and whenever an
announcement arrives, or every ``poll_s`` in case one was missed, and loads each new one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from racon.distributed.publish import DEFAULT_PREFIX, PolicyKeys
from racon.runtime.redis_channel import ChannelWaiter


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
        self.keys = PolicyKeys(prefix, run)
        self._errors = (redis.RedisError, OSError)
        self._redis = redis.Redis.from_url(
            url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s
        )
        self._announcements = ChannelWaiter(self._redis, self.keys.channel)
        try:
            # Before the first ``latest``: no announcement falls between.
            self._announcements.subscribe()
        except self._errors as exc:
            raise PolicyRegistryError(f"cannot reach Redis for policy run '{run}': {exc}") from exc

    def latest(self) -> PublishedVersion | None:
        """The newest published version, or None while nothing is published."""
        try:
            info = self._redis.hgetall(self.keys.latest)
        except self._errors as exc:
            raise PolicyRegistryError(f"reading {self.keys.latest}: {exc}") from exc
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

    def wait(self, timeout: float) -> bool:
        """Block until a version is announced (True) or ``timeout`` s passed (False)."""
        return self._announcements.wait(timeout)

    def close(self) -> None:
        self._announcements.close()
        self._redis.close()
