"""The retrieval environment's kNN search over named clip databases (the paper's Fig. 3).

:class:`Retriever` is the one interface; :class:`LocalRetriever` answers in process and
``racon.api.client.GrpcRetriever`` over the network, with the same answers. Queries are raw
(unnormalised) in a named feature layout; the retriever normalises them with the database's
key statistics, applies the weights (``Q = w ⊙ q``) and returns the nearest clips.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from racon.database.clipdb import ClipDatabase
from racon.database.features import LAYOUTS, LOCOMOTION_V1
from racon.database.summary import summarize
from racon.retrieval.index import KnnIndex, build_index


class RetrievalError(ValueError):
    """A retrieval that cannot be answered; the subclass says why."""


class LayoutMismatch(RetrievalError):
    """The query's feature layout (name or width) is not the database's."""


class UnknownDatabase(RetrievalError, LookupError):
    """No database of that name is registered."""

    def __str__(self) -> str:  # LookupError would quote the message like a KeyError
        return str(self.args[0]) if self.args else ""


class BadQuery(RetrievalError):
    """NaN or infinite values, wrong shapes, or k out of range."""


@dataclass(frozen=True)
class Retrieval:
    ids: np.ndarray  # (N, k) int64 clip indices into the database, nearest first
    distances: np.ndarray  # (N, k) float32 squared L2 distances between Q and the keys
    database: str
    version: int


@runtime_checkable
class Retriever(Protocol):
    def retrieve(
        self,
        database: str,
        queries: np.ndarray,
        weights: np.ndarray | None = None,
        k: int = 1,
        layout: str = LOCOMOTION_V1.name,
    ) -> Retrieval: ...

    def databases(self) -> list[dict]: ...


@dataclass(frozen=True)
class DatabaseEntry:
    """One served database: immutable, replaced whole on re-registration."""

    name: str
    version: int
    db: ClipDatabase
    index: KnnIndex
    summary: dict
    registered_at: float  # unix time, s
    index_build_s: float

    def info(self) -> dict:
        return {
            "name": self.name,
            "version": self.version,
            "clips": self.db.num_clips,
            "layout": self.db.layout.name,
            "feature_width": self.db.layout.width,
            "registered_at": self.registered_at,
            "index_build_s": self.index_build_s,
            "summary": self.summary,
        }


@dataclass(frozen=True)
class DatabaseEvent:
    kind: str  # "registered" or "removed"
    name: str
    version: int
    info: dict | None = None  # the entry's info() when registered


def check_queries(
    queries: np.ndarray,
    weights: np.ndarray | None,
    k: int,
    layout: str,
    db: ClipDatabase,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Validated float32 (N, D) queries and weights, or the error that says what is wrong."""
    name = db.name
    if layout != db.layout.name:
        known = LAYOUTS.get(layout)
        width = f" ({known.width} wide)" if known else ""
        raise LayoutMismatch(
            f"query layout '{layout}'{width} differs from database '{name}' layout "
            f"'{db.layout.name}' ({db.layout.width} wide)"
        )
    q = np.asarray(queries, dtype=np.float32)
    if q.ndim == 1:
        q = q[None, :]
    width = db.layout.width
    if q.ndim != 2 or q.shape[0] == 0:
        raise BadQuery(f"queries must be a non-empty (N, {width}) array, got shape {q.shape}")
    if q.shape[1] != width:
        raise LayoutMismatch(
            f"query width {q.shape[1]} differs from database '{name}' layout "
            f"'{db.layout.name}' width {width} (query layout given: '{layout}')"
        )
    if not np.isfinite(q).all():
        raise BadQuery("queries hold NaN or infinite values")
    w = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float32)
        if w.ndim == 1:
            w = w[None, :]
        if w.shape not in ((q.shape[0], width), (1, width)):
            raise BadQuery(f"weights must be ({q.shape[0]}, {width}) or ({width},), got {w.shape}")
        if not np.isfinite(w).all():
            raise BadQuery("weights hold NaN or infinite values")
    if not 1 <= k <= db.num_clips:
        raise BadQuery(f"k must be between 1 and {db.num_clips} (database '{name}'), got {k}")
    return q, w


class LocalRetriever:
    """In-process retriever over databases registered by name.

    ``register`` builds the index off to the side, then swaps the new entry in by replacing
    one dictionary reference; ``retrieve`` reads that reference once, so a query sees either
    the old database or the new one, never a half-built one, and takes no lock.
    """

    def __init__(self, index_kind: str = "hnsw", **index_settings):
        self.index_kind = index_kind
        self.index_settings = index_settings
        self._entries: dict[str, DatabaseEntry] = {}
        self._write = threading.Lock()  # serialises writers (version numbers), not readers
        self._listeners: list[Callable[[DatabaseEvent], None]] = []

    # --- registration --------------------------------------------------------------

    def build_entry(
        self, name: str, db: ClipDatabase, version: int, registered_at: float | None = None
    ) -> DatabaseEntry:
        """An entry with its index, built without touching what is served."""
        t0 = time.perf_counter()
        index = build_index(db.normalized_keys(), self.index_kind, **self.index_settings)
        return DatabaseEntry(
            name=name,
            version=version,
            db=db,
            index=index,
            summary=summarize(db),
            registered_at=registered_at if registered_at is not None else time.time(),
            index_build_s=time.perf_counter() - t0,
        )

    def register(
        self,
        name: str,
        db: ClipDatabase,
        version: int | None = None,
        registered_at: float | None = None,
    ) -> DatabaseEntry:
        """Serve ``db`` as ``name``; version is the previous one + 1 unless given (a store's)."""
        if version is None:
            current = self._entries.get(name)
            version = current.version + 1 if current else 1
        entry = self.build_entry(name, db, version, registered_at)
        return self.install(entry)

    def install(self, entry: DatabaseEntry) -> DatabaseEntry:
        """Swap a built entry in (an older version than the one served is ignored)."""
        with self._write:
            current = self._entries.get(entry.name)
            if current is not None and current.version > entry.version:
                return current
            self._entries = {**self._entries, entry.name: entry}
        self._emit(DatabaseEvent("registered", entry.name, entry.version, entry.info()))
        return entry

    def unregister(self, name: str) -> int:
        """Stop serving ``name``; returns the version that was served."""
        with self._write:
            entries = dict(self._entries)
            entry = entries.pop(name, None)
            if entry is None:
                raise UnknownDatabase(f"no database named '{name}' is registered")
            self._entries = entries
        self._emit(DatabaseEvent("removed", name, entry.version))
        return entry.version

    def add_listener(self, fn: Callable[[DatabaseEvent], None]) -> Callable[[], None]:
        """Call ``fn`` after every change; returns a function that removes it."""
        self._listeners.append(fn)
        return lambda: self._listeners.remove(fn) if fn in self._listeners else None

    def _emit(self, event: DatabaseEvent) -> None:
        for fn in list(self._listeners):
            fn(event)

    # --- queries ---------------------------------------------------------------------

    def entry(self, name: str) -> DatabaseEntry:
        entry = self._entries.get(name)
        if entry is None:
            known = ", ".join(sorted(self._entries)) or "none"
            raise UnknownDatabase(f"no database named '{name}' is registered (served: {known})")
        return entry

    def database(self, name: str) -> ClipDatabase:
        """The clip database served as ``name`` (values: frames of the retrieved clips)."""
        return self.entry(name).db

    def retrieve(
        self,
        database: str,
        queries: np.ndarray,
        weights: np.ndarray | None = None,
        k: int = 1,
        layout: str = LOCOMOTION_V1.name,
    ) -> Retrieval:
        return self.retrieve_in(self.entry(database), queries, weights, k, layout)

    @staticmethod
    def retrieve_in(
        entry: DatabaseEntry,
        queries: np.ndarray,
        weights: np.ndarray | None = None,
        k: int = 1,
        layout: str = LOCOMOTION_V1.name,
    ) -> Retrieval:
        """:meth:`retrieve` against one entry (a caller that also needs its clips' frames
        holds the entry, so both come from the same version)."""
        db = entry.db
        q, w = check_queries(queries, weights, k, layout, db)
        big_q = (q - db.key_mean) / db.key_std
        if w is not None:
            big_q = w * big_q
        ids, dist = entry.index.search(big_q.astype(np.float32, copy=False), k)
        return Retrieval(ids=ids, distances=dist, database=entry.name, version=entry.version)

    def databases(self) -> list[dict]:
        return [e.info() for _, e in sorted(self._entries.items())]

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: str) -> bool:
        return name in self._entries


def local_retriever(databases: dict[str, ClipDatabase]) -> LocalRetriever:
    """A LocalRetriever (default index) serving each database under its key."""
    retriever = LocalRetriever()
    for name, db in databases.items():
        retriever.register(name, db)
    return retriever


@dataclass
class ClipWindow:
    """Frames of retrieved clips, looked up in the database (the *values* of retrieval)."""

    qpos: np.ndarray  # (N, F, 35)
    qvel: np.ndarray  # (N, F, 34)
    frame_index: np.ndarray = field(repr=False)  # (N, F) rows into the database's frames


def clip_values(db: ClipDatabase, ids: np.ndarray) -> ClipWindow:
    """The qpos/qvel frames (N, F, ...) of clips ``ids`` (N,) of ``db``, as stored."""
    ids = np.asarray(ids, dtype=np.int64)
    if ids.ndim != 1 or np.any(ids < 0) or np.any(ids >= db.num_clips):
        raise BadQuery(f"clip ids must be (N,) in [0, {db.num_clips}), got {ids!r}")
    frames = db.clip_frame_indices(ids)
    return ClipWindow(qpos=db.qpos[frames], qvel=db.qvel[frames], frame_index=frames)
