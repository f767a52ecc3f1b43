"""Where registered databases live: the source of truth that retriever replicas follow.

Two stores with one interface (:class:`DatabaseStore`):

- :class:`FileStore` (the default when no Redis is given): a folder holding, per database,
  its versions as ``racon db build`` folders and a ``current.json`` naming the served one;
  writers take a file lock, the switch to a new version is one atomic rename.
- :class:`RedisStore`: a hash of name -> metadata (version, time, size), each version's
  arrays and manifest as one npz blob, a per-name version counter, and a pub/sub channel
  announcing every change.

Versions only grow: a re-registration, and a registration after a deletion, get the next
number, so a replica can tell new from old by comparing one integer. Indexes are not
stored: they are caches that each replica rebuilds (see :mod:`racon.retrieval.sync`).
Arrays are read with ``allow_pickle=False`` only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import io
import json
import os
import re
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from racon.database.clipdb import (
    ARRAY_NAMES,
    FORMAT,
    FORMAT_VERSION,
    ClipDatabase,
    DatabaseError,
)
from racon.retrieval.retriever import RetrievalError, UnknownDatabase
from racon.runtime.redis_channel import ChannelWaiter

NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")
MANIFEST_ARRAY = "manifest_json"  # the manifest as UTF-8 bytes inside the npz blob


class DatabaseExists(RetrievalError):
    """A database of that name is registered and replacing it was not asked for."""


class InvalidName(RetrievalError):
    """A database name that is not lower-case letters, digits, '-' and '_' (64 at most)."""


class StoreError(RuntimeError):
    """The store cannot be reached or holds something unreadable."""


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise InvalidName(
            f"invalid database name {name!r}: use 1-64 of a-z, 0-9, '-', '_', "
            "starting with a letter or digit"
        )
    return name


@dataclass(frozen=True)
class StoredInfo:
    name: str
    version: int
    registered_at: float  # unix time, s
    clips: int
    layout: str
    size_bytes: int

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> StoredInfo:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})


def renamed(db: ClipDatabase, name: str) -> ClipDatabase:
    """``db`` under its registered name (the manifest keeps what it was built as)."""
    if db.manifest.get("name") == name:
        return db
    manifest = {**db.manifest, "name": name, "built_as": db.manifest.get("name")}
    return dataclasses.replace(db, manifest=manifest, _derived={})


def encode_database(db: ClipDatabase) -> bytes:
    """One npz blob: the arrays of ``arrays.npz`` plus the manifest as UTF-8 JSON bytes."""
    buf = io.BytesIO()
    manifest = np.frombuffer(json.dumps(db.manifest).encode(), dtype=np.uint8)
    np.savez(buf, **{k: getattr(db, k) for k in ARRAY_NAMES}, **{MANIFEST_ARRAY: manifest})
    return buf.getvalue()


def decode_database(blob: bytes) -> ClipDatabase:
    """The database in a blob from :func:`encode_database`; validated, never unpickled."""
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as arrays:
            data = {k: arrays[k] for k in ARRAY_NAMES}
            manifest = json.loads(arrays[MANIFEST_ARRAY].tobytes().decode())
    except (OSError, KeyError, ValueError) as exc:
        raise DatabaseError(f"unreadable database blob ({exc})") from exc
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        raise DatabaseError("database blob is not a readable racon-clipdb")
    db = ClipDatabase(manifest=manifest, **data)
    db.validate()
    return db


class DatabaseStore(Protocol):
    """The registry of databases shared by retriever replicas."""

    def put(self, name: str, db: ClipDatabase, replace: bool = False) -> StoredInfo:
        """Store ``db`` as the next version of ``name``; DatabaseExists unless ``replace``."""
        ...

    def load(self, name: str) -> tuple[ClipDatabase, StoredInfo]:
        """The current version of ``name`` (UnknownDatabase if there is none)."""
        ...

    def delete(self, name: str) -> StoredInfo:
        """Remove ``name``; returns what was stored (UnknownDatabase if nothing)."""
        ...

    def list(self) -> dict[str, StoredInfo]: ...

    def wait(self, timeout: float) -> bool:
        """Block until a change may have happened (True) or ``timeout`` s passed (False)."""
        ...

    def close(self) -> None: ...

    def describe(self) -> str: ...


# --- the embedded file store ------------------------------------------------------------


class FileStore:
    """A folder: ``NAME/vNNNNNN/`` database folders, ``NAME/current.json``, ``NAME/counter``.

    Several processes may share the folder: writers serialise on ``.lock`` (flock); readers
    take no lock and see either the old ``current.json`` or the new one (atomic rename).
    The previous version's folder is kept until the next change so a reader that just read
    the old ``current.json`` can still load it.
    """

    CURRENT = "current.json"
    COUNTER = "counter"

    def __init__(self, root: str | Path, poll_s: float = 0.25):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.poll_s = poll_s
        self._closed = threading.Event()

    def describe(self) -> str:
        return f"file store {self.root}"

    @contextlib.contextmanager
    def _locked(self):
        with open(self.root / ".lock", "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def _read_current(self, name: str) -> StoredInfo | None:
        try:
            return StoredInfo.from_json(json.loads((self.root / name / self.CURRENT).read_text()))
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError) as exc:
            raise StoreError(f"{self.root / name / self.CURRENT}: unreadable ({exc})") from exc

    def _write_json(self, path: Path, data: dict) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, path)

    def _prune(self, folder: Path, keep: set[int]) -> None:
        for child in folder.glob("v*"):
            if child.is_dir() and child.name[1:].isdigit() and int(child.name[1:]) not in keep:
                shutil.rmtree(child, ignore_errors=True)

    def put(self, name: str, db: ClipDatabase, replace: bool = False) -> StoredInfo:
        check_name(name)
        db = renamed(db, name)
        folder = self.root / name
        with self._locked():
            current = self._read_current(name)
            if current is not None and not replace:
                raise DatabaseExists(
                    f"database '{name}' exists (version {current.version}); "
                    "ask to replace it to register a new version"
                )
            folder.mkdir(exist_ok=True)
            counter = folder / self.COUNTER
            last = int(counter.read_text()) if counter.exists() else 0
            version = last + 1
            target = db.save(folder / f"v{version:06d}")
            size = sum(p.stat().st_size for p in target.iterdir())
            info = StoredInfo(name, version, time.time(), db.num_clips, db.layout.name, size)
            (folder / f".{self.COUNTER}.tmp").write_text(str(version))
            os.replace(folder / f".{self.COUNTER}.tmp", counter)
            self._write_json(folder / self.CURRENT, info.to_json())
            self._prune(folder, {version, current.version} if current else {version})
        return info

    def load(self, name: str) -> tuple[ClipDatabase, StoredInfo]:
        check_name(name)
        for _ in range(3):
            info = self._read_current(name)
            if info is None:
                raise UnknownDatabase(f"no database named '{name}' in {self.describe()}")
            try:
                return renamed(
                    ClipDatabase.load(self.root / name / f"v{info.version:06d}"), name
                ), info
            except DatabaseError:
                if self._read_current(name) == info:  # not a race with a writer: really bad
                    raise
        raise StoreError(f"database '{name}' kept changing while being read")

    def delete(self, name: str) -> StoredInfo:
        check_name(name)
        folder = self.root / name
        with self._locked():
            info = self._read_current(name)
            if info is None:
                raise UnknownDatabase(f"no database named '{name}' in {self.describe()}")
            (folder / self.CURRENT).unlink()
            self._prune(folder, {info.version})  # a reader in flight may still load it
        return info

    def list(self) -> dict[str, StoredInfo]:
        out = {}
        for child in sorted(self.root.iterdir()):
            if child.is_dir() and NAME_PATTERN.fullmatch(child.name):
                info = self._read_current(child.name)
                if info is not None:
                    out[child.name] = info
        return out

    def wait(self, timeout: float) -> bool:
        # No notifications between processes: the follower polls list(), which is cheap.
        self._closed.wait(min(timeout, self.poll_s))
        return not self._closed.is_set()

    def close(self) -> None:
        self._closed.set()


# --- the Redis store ----------------------------------------------------------------------

# KEYS: index hash, blob key; ARGV: name, version, info json, replace flag, channel, event.
_COMMIT = """
local current = redis.call('HGET', KEYS[1], ARGV[1])
if current then
  local info = cjson.decode(current)
  if ARGV[4] ~= '1' then return {'exists', tostring(info['version'])} end
  local v = tostring(info['version'])
  if tonumber(v) >= tonumber(ARGV[2]) then return {'stale', v} end
end
redis.call('HSET', KEYS[1], ARGV[1], ARGV[3])
redis.call('PUBLISH', ARGV[5], ARGV[6])
if current then return {'replaced', tostring(cjson.decode(current)['version'])} end
return {'new', '0'}
"""

# KEYS: index hash, counter key; ARGV: name, channel.
_DELETE = """
local current = redis.call('HGET', KEYS[1], ARGV[1])
if not current then return false end
redis.call('HDEL', KEYS[1], ARGV[1])
local info = cjson.decode(current)
redis.call('INCR', KEYS[2])
local event = cjson.encode({kind='removed', name=ARGV[1], version=info['version']})
redis.call('PUBLISH', ARGV[2], event)
return current
"""


class RedisStore:
    """Databases in Redis under ``prefix``: ``{prefix}databases`` (hash name -> info JSON),
    ``{prefix}blob:{name}:{version}`` (npz bytes), ``{prefix}counter:{name}`` (versions) and
    the channel ``{prefix}changes`` (JSON events). The previous version's blob is kept one
    change longer so a reader that just read the old info can still load it."""

    def __init__(
        self, url: str = "redis://127.0.0.1:6379/0", prefix: str = "racon:", timeout_s: float = 5
    ):
        import redis

        self.url = url
        self.prefix = prefix
        self._redis = redis.Redis.from_url(
            url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s,
            health_check_interval=30,
        )  # fmt: skip
        try:
            self._redis.ping()
        except redis.RedisError as exc:
            raise StoreError(f"cannot reach Redis at {url}: {exc}") from exc
        self._commit = self._redis.register_script(_COMMIT)
        self._delete = self._redis.register_script(_DELETE)
        self._changes = ChannelWaiter(self._redis, self.channel)

    def describe(self) -> str:
        return f"Redis store {self.url} (prefix '{self.prefix}')"

    @property
    def index_key(self) -> str:
        return f"{self.prefix}databases"

    @property
    def channel(self) -> str:
        return f"{self.prefix}changes"

    def _blob_key(self, name: str, version: int) -> str:
        return f"{self.prefix}blob:{name}:{version}"

    def _counter_key(self, name: str) -> str:
        return f"{self.prefix}counter:{name}"

    def _info(self, name: str) -> StoredInfo | None:
        raw = self._redis.hget(self.index_key, name)
        return StoredInfo.from_json(json.loads(raw)) if raw else None

    def put(self, name: str, db: ClipDatabase, replace: bool = False) -> StoredInfo:
        check_name(name)
        current = self._info(name)
        if current is not None and not replace:
            raise DatabaseExists(
                f"database '{name}' exists (version {current.version}); "
                "ask to replace it to register a new version"
            )
        db = renamed(db, name)
        blob = encode_database(db)
        version = int(self._redis.incr(self._counter_key(name)))
        blob_key = self._blob_key(name, version)
        self._redis.set(blob_key, blob)
        info = StoredInfo(name, version, time.time(), db.num_clips, db.layout.name, len(blob))
        event = json.dumps({"kind": "registered", "name": name, "version": version})
        status, previous = self._commit(
            keys=[self.index_key, blob_key],
            args=[name, version, json.dumps(info.to_json()), int(replace), self.channel, event],
        )
        status, previous = status.decode(), int(previous)
        if status in ("exists", "stale"):
            self._redis.delete(blob_key)
            if status == "exists":
                raise DatabaseExists(
                    f"database '{name}' exists (version {previous}); "
                    "ask to replace it to register a new version"
                )
            raise StoreError(f"database '{name}': version {previous} was stored meanwhile")
        if previous:  # keep the previous blob (readers in flight), drop the one before it
            self._drop_blobs(name, keep={version, previous})
        return info

    def _drop_blobs(self, name: str, keep: set[int]) -> None:
        pattern = f"{self.prefix}blob:{name}:*"
        stale = [
            k
            for k in self._redis.scan_iter(match=pattern, count=100)
            if int(k.rsplit(b":", 1)[1]) not in keep
        ]
        if stale:
            self._redis.delete(*stale)

    def load(self, name: str) -> tuple[ClipDatabase, StoredInfo]:
        check_name(name)
        for _ in range(3):
            info = self._info(name)
            if info is None:
                raise UnknownDatabase(f"no database named '{name}' in {self.describe()}")
            blob = self._redis.get(self._blob_key(name, info.version))
            if blob is not None:
                return decode_database(blob), info
        raise StoreError(f"database '{name}' kept changing while being read")

    def delete(self, name: str) -> StoredInfo:
        check_name(name)
        raw = self._delete(
            keys=[self.index_key, self._counter_key(name)], args=[name, self.channel]
        )
        if raw is None:
            raise UnknownDatabase(f"no database named '{name}' in {self.describe()}")
        info = StoredInfo.from_json(json.loads(raw))
        self._drop_blobs(name, keep={info.version})
        return info

    def list(self) -> dict[str, StoredInfo]:
        raw = self._redis.hgetall(self.index_key)
        return {k.decode(): StoredInfo.from_json(json.loads(v)) for k, v in sorted(raw.items())}

    def wait(self, timeout: float) -> bool:
        """Wait for a message on the changes channel (subscribed on first use)."""
        return self._changes.wait(timeout)

    def purge(self) -> int:
        """Delete every key under the prefix (tests, `racon retriever purge`)."""
        keys = list(self._redis.scan_iter(match=f"{self.prefix}*", count=500))
        if keys:
            self._redis.delete(*keys)
        return len(keys)

    def close(self) -> None:
        self._changes.close()
        self._redis.close()


def open_store(redis_url: str | None = None, folder: str | Path | None = None, **kw):
    """Redis when a URL is given (the source of truth for several replicas), else a folder."""
    if redis_url:
        return RedisStore(redis_url, **kw)
    if folder is None:
        from racon.database.registry import cache_dir

        folder = cache_dir() / "retriever"
    return FileStore(folder)
