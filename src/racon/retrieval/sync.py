"""A retriever replica following a store: what the store holds is what the replica serves.

On start the follower loads every stored database (a replica that was down catches up);
then it waits for change notifications (Redis pub/sub) or polls (file store, and as a
safety net for missed messages) and rebuilds the index of any database whose stored version
is newer than the served one, off to the side, before swapping it in.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from racon.database.clipdb import ClipDatabase
from racon.retrieval.retriever import DatabaseEntry, LocalRetriever, UnknownDatabase
from racon.retrieval.store import DatabaseStore, StoredInfo

log = logging.getLogger(__name__)


class StoreFollower:
    def __init__(
        self,
        store: DatabaseStore,
        retriever: LocalRetriever,
        poll_s: float = 1.0,
        on_error: Callable[[str, Exception], None] | None = None,
    ):
        self.store = store
        self.retriever = retriever
        self.poll_s = poll_s
        self.on_error = on_error
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sync_lock = threading.RLock()  # one reconciliation or install at a time
        self.last_sync: float | None = None  # unix time of the last complete sync
        self.errors: dict[str, str] = {}  # name -> last error while loading it

    # --- reconciliation -----------------------------------------------------------------

    def sync_once(self) -> list[str]:
        """Make the retriever serve exactly what the store holds; returns what changed."""
        with self._sync_lock:
            listing = self.store.list()
            changed = []
            for name, info in listing.items():
                if self._served_version(name) < info.version and self._load(name, info):
                    changed.append(name)
            for name in self.retriever.names():
                if name not in listing:
                    try:
                        self.retriever.unregister(name)
                        changed.append(name)
                    except UnknownDatabase:
                        pass
            self.last_sync = time.time()
            return changed

    def _served_version(self, name: str) -> int:
        try:
            return self.retriever.entry(name).version
        except UnknownDatabase:
            return 0

    def _load(self, name: str, info: StoredInfo) -> bool:
        try:
            db, info = self.store.load(name)
            self.install(name, db, info)
            self.errors.pop(name, None)
            return True
        except UnknownDatabase:
            return False  # deleted meanwhile; the next sync unregisters it
        except Exception as exc:  # one unreadable database must not stop the others
            log.exception("cannot load database %s v%s", name, info.version)
            self.errors[name] = f"{type(exc).__name__}: {exc}"
            if self.on_error:
                self.on_error(name, exc)
            return False

    def install(self, name: str, db: ClipDatabase, info: StoredInfo) -> DatabaseEntry:
        """Serve a database just stored (by this process) without waiting for the loop."""
        with self._sync_lock:
            if self._served_version(name) >= info.version:
                return self.retriever.entry(name)
            return self.retriever.register(
                name, db, version=info.version, registered_at=info.registered_at
            )

    def remove(self, name: str) -> None:
        try:
            self.retriever.unregister(name)
        except UnknownDatabase:
            pass

    # --- background loop ------------------------------------------------------------------

    def start(self, initial: bool = True) -> StoreFollower:
        if initial:
            self.sync_once()
        self._thread = threading.Thread(target=self._run, name="store-follower", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.store.wait(self.poll_s)
                if self._stop.is_set():
                    break
                self.sync_once()
            except Exception:
                log.exception("store sync failed; retrying")
                self._stop.wait(self.poll_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
