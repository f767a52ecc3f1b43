"""Policy versions in Redis, so serving controllers can hot-swap what the trainer learns.

Keys (``prefix`` defaults to ``racon:policy:``, ``run`` is the training config's name):

``{prefix}{run}:v{version}``  the policy's safetensors bytes (``codec.encode_policy``: the
                              ``ctrl.*``/``retr.*`` tensors with checkpoint metadata)
``{prefix}{run}:latest``      a hash: ``version``, ``key`` (of the bytes), ``iteration``,
                              ``samples``, ``sha256``, ``published_unix_s``
``{prefix}{run}:events``      a pub/sub channel: the version number, once it is readable

The bytes are written before ``latest`` moves (one MULTI/EXEC), so a reader that sees a
version can always fetch it; the oldest versions beyond ``keep`` are deleted.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

DEFAULT_PREFIX = "racon:policy:"


class PublishError(RuntimeError):
    """Redis could not be reached or refused the write."""


@dataclass(frozen=True)
class PolicyKeys:
    """The Redis names of one run's policies (the table above); the trainer writes them and
    serving controllers read them, so both take them from here."""

    prefix: str
    run: str

    def version(self, version: int) -> str:
        return f"{self.prefix}{self.run}:v{version}"

    @property
    def latest(self) -> str:
        return f"{self.prefix}{self.run}:latest"

    @property
    def channel(self) -> str:
        return f"{self.prefix}{self.run}:events"


@dataclass
class PolicyPublisher:
    url: str
    run: str
    prefix: str = DEFAULT_PREFIX
    keep: int = 3
    timeout_s: float = 5.0

    def __post_init__(self) -> None:
        import redis

        self.keys = PolicyKeys(self.prefix, self.run)
        self._errors = (redis.RedisError, OSError)
        self._redis = redis.Redis.from_url(
            self.url, socket_timeout=self.timeout_s, socket_connect_timeout=self.timeout_s
        )
        try:
            self._redis.ping()
        except self._errors as exc:
            raise PublishError(f"no Redis at {self.url}: {exc}") from exc

    def publish(self, version: int, blob: bytes, iteration: int, samples: int) -> str:
        key = self.keys.version(version)
        info = {
            "version": version,
            "key": key,
            "iteration": iteration,
            "samples": samples,
            "sha256": hashlib.sha256(blob).hexdigest(),
            "published_unix_s": f"{time.time():.3f}",
        }
        try:
            pipe = self._redis.pipeline(transaction=True)
            pipe.set(key, blob)
            pipe.hset(self.keys.latest, mapping=info)
            if version - self.keep >= 0:
                pipe.delete(self.keys.version(version - self.keep))
            pipe.publish(self.keys.channel, str(version))
            pipe.execute()
        except self._errors as exc:
            raise PublishError(f"publishing v{version} to {self.url} failed: {exc}") from exc
        return key

    def close(self) -> None:
        self._redis.close()


def latest_policy(
    url: str, run: str, prefix: str = DEFAULT_PREFIX, timeout_s: float = 5.0
) -> tuple[int, bytes] | None:
    """The newest published version and its bytes, or None when nothing is published."""
    import redis

    r = redis.Redis.from_url(url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s)
    try:
        info = r.hgetall(PolicyKeys(prefix, run).latest)
        if not info:
            return None
        blob = r.get(info[b"key"].decode())
        if blob is None:
            return None
        return int(info[b"version"]), blob
    finally:
        r.close()
